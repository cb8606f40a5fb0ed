# The VTK-free traversal/integration and image metrics live in Core/ (a static library the C++
# tests link directly); the VTK classes convert, call it and draw.
file(GLOB _tc_rendering_core CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/Core/*.cxx")
add_library(TetraCastRenderingCore STATIC ${_tc_rendering_core})
target_include_directories(TetraCastRenderingCore PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/Core")
find_package(Threads REQUIRED)
target_link_libraries(TetraCastRenderingCore PUBLIC OpenImageIO::OpenImageIO Threads::Threads)
# Internal to the module's shared library, as the filters' core: hidden, so that the core's calls
# between its files bind directly (not through the PLT, e.g. the per-ray boundary search) and the
# library exports none of the core's functions.
set_target_properties(TetraCastRenderingCore PROPERTIES
  CXX_VISIBILITY_PRESET hidden
  VISIBILITY_INLINES_HIDDEN ON)

vtk_module_add_module(TetraCast::Rendering
  CLASSES
    vtkTetraRayCastMapper
    vtkAdaptiveVolumeMapper
    vtkTetraCastImageComparator)
vtk_module_link(TetraCast::Rendering PRIVATE TetraCastRenderingCore)
