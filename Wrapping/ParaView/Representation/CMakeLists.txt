# ParaView-only module of the plugin: the "TetraCast Volume" representation.
vtk_module_add_module(TetraCast::ParaViewRepresentation
  CLASSES
    vtkTetraCastVolumeRepresentation)
