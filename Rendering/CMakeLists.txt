# The VTK-free traversal/integration and image metrics live in Core/ (a static library the C++
# tests link directly); the VTK classes convert, call it and draw.
file(GLOB _tc_rendering_core CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/Core/*.cxx")
add_library(TetraCastRenderingCore STATIC ${_tc_rendering_core})
target_include_directories(TetraCastRenderingCore PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/Core")
find_package(Threads REQUIRED)
target_link_libraries(TetraCastRenderingCore PUBLIC OpenImageIO::OpenImageIO Threads::Threads)

vtk_module_add_module(TetraCast::Rendering
  CLASSES
    vtkTetraRayCastMapper
    vtkAdaptiveVolumeMapper
    vtkTetraCastImageComparator)
vtk_module_link(TetraCast::Rendering PRIVATE TetraCastRenderingCore)
