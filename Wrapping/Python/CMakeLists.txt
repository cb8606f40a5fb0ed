# Pure-Python part of the `tetracast` package (CLI, report, helpers): copied next to the wrapped
# modules in the build tree, so the build tree's lib/python3/dist-packages is importable, and
# installed beside them.
file(GLOB_RECURSE _tc_py_files CONFIGURE_DEPENDS RELATIVE "${CMAKE_CURRENT_SOURCE_DIR}"
  "${CMAKE_CURRENT_SOURCE_DIR}/tetracast/*.py")
set(_tc_py_outputs)
foreach (_tc_py IN LISTS _tc_py_files)
  set(_tc_out "${CMAKE_BINARY_DIR}/${TETRACAST_PYTHON_DESTINATION}/${_tc_py}")
  add_custom_command(
    OUTPUT "${_tc_out}"
    DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/${_tc_py}"
    COMMAND "${CMAKE_COMMAND}" -E copy_if_different
            "${CMAKE_CURRENT_SOURCE_DIR}/${_tc_py}" "${_tc_out}"
    COMMENT "Copying ${_tc_py}")
  list(APPEND _tc_py_outputs "${_tc_out}")
  get_filename_component(_tc_py_dir "${_tc_py}" DIRECTORY)
  install(FILES "${CMAKE_CURRENT_SOURCE_DIR}/${_tc_py}"
    DESTINATION "${TETRACAST_PYTHON_DESTINATION}/${_tc_py_dir}")
endforeach ()
add_custom_target(TetraCastPythonFiles ALL DEPENDS ${_tc_py_outputs})

# Lets the build tree's package find the bundled data of its source tree.
file(WRITE "${CMAKE_BINARY_DIR}/${TETRACAST_PYTHON_DESTINATION}/tetracast/_source_dir.txt"
  "${PROJECT_SOURCE_DIR}\n")
install(DIRECTORY "${PROJECT_SOURCE_DIR}/Testing/Data/"
  DESTINATION "${CMAKE_INSTALL_DATADIR}/tetracast/data"
  PATTERN "Baseline" EXCLUDE)
