# The ParaView plugin `TetraCast`: the same two VTK modules, wrapped for ParaView's
# client-server layer, a ParaView-only module with the "TetraCast Volume" representation
# (Representation/), plus the server-manager XML at the top of the source tree.
# Their tests are registered once for both flavours in Testing/, not per module.
# The XML's file name becomes a C identifier in the generated code, so the hyphenated
# top-level paraview-plugin.xml is used under a plain name.
configure_file("${PROJECT_SOURCE_DIR}/paraview-plugin.xml"
  "${CMAKE_CURRENT_BINARY_DIR}/TetraCastServerManager.xml" COPYONLY)
paraview_add_plugin(TetraCast
  VERSION "${PROJECT_VERSION}"
  MODULES TetraCast::Filters TetraCast::Rendering TetraCast::ParaViewRepresentation
  MODULE_FILES
    "${PROJECT_SOURCE_DIR}/Filters/vtk.module"
    "${PROJECT_SOURCE_DIR}/Rendering/vtk.module"
    "${CMAKE_CURRENT_SOURCE_DIR}/Representation/vtk.module"
  MODULE_ARGS
    TEST_DIRECTORY_NAME NONE
  SERVER_MANAGER_XML "${CMAKE_CURRENT_BINARY_DIR}/TetraCastServerManager.xml")
