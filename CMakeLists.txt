# TetraCast: one source tree, two builds.
#   default                 VTK modules TetraCast::Filters and TetraCast::Rendering against the
#                           system VTK 9.1, wrapped for Python as package `tetracast`.
#   -DTETRACAST_PARAVIEW=ON the same modules bundled as ParaView 5.11 plugin `TetraCast`.
cmake_minimum_required(VERSION 3.16)
project(TetraCast VERSION 0.1.0 LANGUAGES C CXX)

option(TETRACAST_PARAVIEW "Build the ParaView plugin instead of the plain VTK modules" OFF)
option(BUILD_TESTING "Build the tests" ON)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if (NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif ()
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(BUILD_SHARED_LIBS ON CACHE BOOL "Build the TetraCast modules as shared libraries")

include(GNUInstallDirs)
include(CTest)

# Debian's interpreter is the one that sees vtkmodules; pin it before VTK/ParaView look for one.
set(Python3_EXECUTABLE "/usr/bin/python3" CACHE FILEPATH "Python used for wrapping and tests")
find_package(Python3 REQUIRED COMPONENTS Interpreter Development)

list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/CMake")
find_package(TetGen REQUIRED)
find_package(OpenImageIO CONFIG REQUIRED)
# Debian's OpenImageIO config names /usr/include/opencv4, which does not exist without OpenCV.
foreach (_tc_dep IN ITEMS OpenImageIO::OpenImageIO OpenImageIO::OpenImageIO_Util)
  if (TARGET ${_tc_dep})
    get_target_property(_tc_dep_inc ${_tc_dep} INTERFACE_INCLUDE_DIRECTORIES)
    if (_tc_dep_inc)
      list(FILTER _tc_dep_inc EXCLUDE REGEX "opencv4")
      set_target_properties(${_tc_dep} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_tc_dep_inc}")
    endif ()
  endif ()
endforeach ()

set(_tc_module_files
  "${CMAKE_CURRENT_SOURCE_DIR}/Filters/vtk.module"
  "${CMAKE_CURRENT_SOURCE_DIR}/Rendering/vtk.module")

if (TETRACAST_PARAVIEW)
  find_package(ParaView 5.11 REQUIRED COMPONENTS
    RemotingCore RemotingServerManager RemotingViews VTKExtensionsCore)
  # paraview_plugin_build adds the folder holding the scanned paraview.plugin as a
  # subdirectory; Wrapping/ParaView/paraview.plugin links to the top-level file so that
  # folder is not the top-level one.
  paraview_plugin_scan(
    PLUGIN_FILES "${CMAKE_CURRENT_SOURCE_DIR}/Wrapping/ParaView/paraview.plugin"
    PROVIDES_PLUGINS _tc_plugins
    ENABLE_BY_DEFAULT ON)
  paraview_plugin_build(
    PLUGINS ${_tc_plugins}
    RUNTIME_DESTINATION "${CMAKE_INSTALL_BINDIR}"
    LIBRARY_DESTINATION "${CMAKE_INSTALL_LIBDIR}"
    LIBRARY_SUBDIRECTORY "paraview-5.11/plugins"
    # The generated help pages need Qt's help tools; the panels keep their documentation.
    DISABLE_XML_DOCUMENTATION ON)
  set(TETRACAST_PLUGIN_DIR
    "${CMAKE_BINARY_DIR}/${CMAKE_INSTALL_LIBDIR}/paraview-5.11/plugins/TetraCast")
else ()
  find_package(VTK 9.1 REQUIRED COMPONENTS
    CommonCore CommonDataModel CommonExecutionModel CommonMath CommonSystem
    FiltersCore FiltersGeneral FiltersGeometry IOImage IOLegacy IOXML IOParallel
    ImagingCore RenderingCore RenderingVolume RenderingVolumeOpenGL2 RenderingOpenGL2
    InteractionStyle RenderingFreeType Python WrappingPythonCore)
  vtk_module_scan(
    MODULE_FILES ${_tc_module_files}
    REQUEST_MODULES TetraCast::Filters TetraCast::Rendering
    PROVIDES_MODULES _tc_modules
    ENABLE_TESTS OFF)
  vtk_module_build(
    MODULES ${_tc_modules}
    INSTALL_EXPORT TetraCast
    CMAKE_DESTINATION "${CMAKE_INSTALL_LIBDIR}/cmake/TetraCast"
    HEADERS_DESTINATION "${CMAKE_INSTALL_INCLUDEDIR}/tetracast"
    VERSION "${PROJECT_VERSION}"
    SOVERSION 1
    TEST_DIRECTORY_NAME NONE)

  configure_file("${CMAKE_CURRENT_SOURCE_DIR}/CMake/TetraCastConfig.cmake.in"
    "${CMAKE_BINARY_DIR}/${CMAKE_INSTALL_LIBDIR}/cmake/TetraCast/TetraCastConfig.cmake" @ONLY)
  install(FILES "${CMAKE_BINARY_DIR}/${CMAKE_INSTALL_LIBDIR}/cmake/TetraCast/TetraCastConfig.cmake"
    DESTINATION "${CMAKE_INSTALL_LIBDIR}/cmake/TetraCast")

  set(TETRACAST_PYTHON_DESTINATION "${CMAKE_INSTALL_LIBDIR}/python3/dist-packages")
  # The wrapped modules sit in <prefix>/lib/python3/dist-packages/tetracast; the libraries in
  # <prefix>/lib.
  set(CMAKE_INSTALL_RPATH "$ORIGIN/../../..:$ORIGIN")
  vtk_module_wrap_python(
    MODULES ${_tc_modules}
    TARGET TetraCast::Python
    PYTHON_PACKAGE tetracast
    MODULE_DESTINATION "${TETRACAST_PYTHON_DESTINATION}"
    LIBRARY_DESTINATION "${CMAKE_INSTALL_LIBDIR}"
    CMAKE_DESTINATION "${CMAKE_INSTALL_LIBDIR}/cmake/TetraCast"
    INSTALL_EXPORT TetraCastPython
    INSTALL_HEADERS OFF
    BUILD_STATIC OFF)
  foreach (_tc_module IN LISTS _tc_modules)
    string(REPLACE "TetraCast::" "TetraCast" _tc_pymod "${_tc_module}")
    if (TARGET ${_tc_pymod}Python)
      set_target_properties(${_tc_pymod}Python PROPERTIES
        INSTALL_RPATH "$ORIGIN/../../..")
    endif ()
  endforeach ()
  add_subdirectory(Wrapping/Python)
endif ()

if (BUILD_TESTING)
  add_subdirectory(Testing)
endif ()
