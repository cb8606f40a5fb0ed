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

# The same modules wrapped for ParaView's Python (pvpython/pvbatch use ParaView's VTK 9.2, so
# the VTK-flavour package cannot be imported there): the package `tetracast` in
# <build>/lib/python3/dist-packages, with the pure-Python part of Wrapping/Python/tetracast
# copied beside it. In pvpython: PYTHONPATH=<build>/lib/python3/dist-packages, `import tetracast`.
set(_tc_pv_python_destination "${CMAKE_INSTALL_LIBDIR}/python3/dist-packages")
vtk_module_wrap_python(
  MODULES TetraCast::Filters TetraCast::Rendering TetraCast::ParaViewRepresentation
  TARGET TetraCast::ParaViewPython
  PYTHON_PACKAGE tetracast
  MODULE_DESTINATION "${_tc_pv_python_destination}"
  LIBRARY_DESTINATION "${CMAKE_INSTALL_LIBDIR}"
  INSTALL_HEADERS OFF
  BUILD_STATIC OFF)
file(GLOB _tc_pv_py_files CONFIGURE_DEPENDS RELATIVE "${PROJECT_SOURCE_DIR}/Wrapping/Python"
  "${PROJECT_SOURCE_DIR}/Wrapping/Python/tetracast/*.py")
set(_tc_pv_py_outputs)
foreach (_tc_py IN LISTS _tc_pv_py_files)
  set(_tc_out "${CMAKE_BINARY_DIR}/${_tc_pv_python_destination}/${_tc_py}")
  add_custom_command(
    OUTPUT "${_tc_out}"
    DEPENDS "${PROJECT_SOURCE_DIR}/Wrapping/Python/${_tc_py}"
    COMMAND "${CMAKE_COMMAND}" -E copy_if_different
            "${PROJECT_SOURCE_DIR}/Wrapping/Python/${_tc_py}" "${_tc_out}"
    COMMENT "Copying ${_tc_py} for ParaView's Python")
  list(APPEND _tc_pv_py_outputs "${_tc_out}")
endforeach ()
add_custom_target(TetraCastParaViewPythonFiles ALL DEPENDS ${_tc_pv_py_outputs})
file(WRITE "${CMAKE_BINARY_DIR}/${_tc_pv_python_destination}/tetracast/_source_dir.txt"
  "${PROJECT_SOURCE_DIR}\n")
