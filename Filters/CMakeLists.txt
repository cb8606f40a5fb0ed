# The VTK-free algorithm lives in Core/ (a static library the C++ tests link directly); the
# VTK class converts, calls it and attaches results.
file(GLOB _tc_filters_core CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/Core/*.cxx")
add_library(TetraCastFiltersCore STATIC ${_tc_filters_core})
target_include_directories(TetraCastFiltersCore PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/Core")
target_link_libraries(TetraCastFiltersCore PUBLIC TetGen::TetGen)
# The voxel loops' variants (Core/SimdKernels.h) give bit-identical meshes only without fused
# multiply-adds; GCC contracts by default in C++ when the target has FMA (e.g. -march=native).
target_compile_options(TetraCastFiltersCore PRIVATE
  $<$<CXX_COMPILER_ID:GNU,Clang>:-ffp-contract=off>)
# Internal to the module's shared library: hidden, so that the core's calls between its files
# bind directly (not through the PLT, e.g. the per-cell BarycentricMap of every evaluation) and
# the library exports none of the core's functions.
set_target_properties(TetraCastFiltersCore PROPERTIES
  CXX_VISIBILITY_PRESET hidden
  VISIBILITY_INLINES_HIDDEN ON)

vtk_module_add_module(TetraCast::Filters
  CLASSES
    vtkAdaptiveTetrahedralReduction
  PRIVATE_HEADERS
    vtkTetraCastSMPFor.h)
vtk_module_link(TetraCast::Filters PRIVATE TetraCastFiltersCore)
