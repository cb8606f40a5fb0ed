# All tests, for both flavours. Every test that opens a window runs under xvfb-run (Debian's VTK
# is GLX-only), and every command has a timeout.
find_program(TETRACAST_XVFB_RUN xvfb-run REQUIRED)
# `xvfb-run -a` picks the first free display from its start number; tests started at the same
# time (ctest -j, or other jobs on the machine) with the same start number can pick the same
# display and lose their X server. tetracast_xvfb(VAR) gives each test its own start number.
# Testing/xvfb_retry.sh reruns a command (and so its X server) whose X connection failed, and
# nothing else.
set_property(GLOBAL PROPERTY TETRACAST_XVFB_NEXT 110)
function (tetracast_xvfb out)
  get_property(n GLOBAL PROPERTY TETRACAST_XVFB_NEXT)
  math(EXPR next "${n} + 7")
  set_property(GLOBAL PROPERTY TETRACAST_XVFB_NEXT ${next})
  set(${out} "${PROJECT_SOURCE_DIR}/Testing/xvfb_retry.sh" ${TETRACAST_XVFB_RUN} -a -n ${n}
    -s "-screen 0 1280x1024x24" PARENT_SCOPE)
endfunction ()
find_program(TETRACAST_TIMEOUT timeout REQUIRED)
set(TETRACAST_SOURCE_DIR "${PROJECT_SOURCE_DIR}")
set(TETRACAST_TEST_OUTPUT "${CMAKE_BINARY_DIR}/Testing/Temporary")
file(MAKE_DIRECTORY "${TETRACAST_TEST_OUTPUT}")
get_filename_component(_tc_shared_data "${PROJECT_SOURCE_DIR}/../shared/data" ABSOLUTE)
set(TETRACAST_SHARED_DATA "${_tc_shared_data}" CACHE PATH "Folder of the shared real data sets")

# VTK-free core tests: plain executables, nonzero exit on failure. The cores are the same code
# in both flavours, so they run once, in the VTK flavour.
foreach (_tc_test IN ITEMS
    "Filters/Testing/Cxx/TestAdaptiveReductionCore.cxx|TetraCastFiltersCore"
    "Rendering/Testing/Cxx/TestTetraRayCasterCore.cxx|TetraCastRenderingCore"
    "Rendering/Testing/Cxx/TestImageCompareCore.cxx|TetraCastRenderingCore")
  string(REPLACE "|" ";" _tc_parts "${_tc_test}")
  list(GET _tc_parts 0 _tc_src)
  list(GET _tc_parts 1 _tc_lib)
  if (EXISTS "${PROJECT_SOURCE_DIR}/${_tc_src}" AND NOT TETRACAST_PARAVIEW)
    get_filename_component(_tc_name "${_tc_src}" NAME_WE)
    add_executable(${_tc_name} "${PROJECT_SOURCE_DIR}/${_tc_src}")
    target_link_libraries(${_tc_name} PRIVATE ${_tc_lib})
    target_include_directories(${_tc_name} PRIVATE "${PROJECT_SOURCE_DIR}/Rendering/Testing/Cxx"
      "${PROJECT_SOURCE_DIR}/Filters/Testing/Cxx")
    add_test(NAME core.${_tc_name}
      COMMAND ${TETRACAST_TIMEOUT} 900 $<TARGET_FILE:${_tc_name}> "${PROJECT_SOURCE_DIR}/Testing/Data"
      WORKING_DIRECTORY "${TETRACAST_TEST_OUTPUT}")
  endif ()
endforeach ()

if (NOT TETRACAST_PARAVIEW)
  add_test(NAME layout.CoreIsVTKFree
    COMMAND bash "${PROJECT_SOURCE_DIR}/scripts/check-core-vtk-free.sh")
  add_test(NAME install.PythonAndCMakePackage
    COMMAND ${TETRACAST_TIMEOUT} 600 bash "${PROJECT_SOURCE_DIR}/scripts/check-install.sh"
            "${CMAKE_BINARY_DIR}")
endif ()

# Core benchmarks (run by the benchmark report, not as tests).
foreach (_tc_bench IN ITEMS
    "Filters/Testing/Cxx/BenchAdaptiveReductionCore.cxx|TetraCastFiltersCore"
    "Rendering/Testing/Cxx/BenchTetraRayCasterCore.cxx|TetraCastRenderingCore")
  string(REPLACE "|" ";" _tc_parts "${_tc_bench}")
  list(GET _tc_parts 0 _tc_src)
  list(GET _tc_parts 1 _tc_lib)
  if (EXISTS "${PROJECT_SOURCE_DIR}/${_tc_src}")
    get_filename_component(_tc_name "${_tc_src}" NAME_WE)
    add_executable(${_tc_name} "${PROJECT_SOURCE_DIR}/${_tc_src}")
    target_link_libraries(${_tc_name} PRIVATE ${_tc_lib})
    target_include_directories(${_tc_name} PRIVATE "${PROJECT_SOURCE_DIR}/Rendering/Testing/Cxx"
      "${PROJECT_SOURCE_DIR}/Filters/Testing/Cxx")
  endif ()
endforeach ()

if (TETRACAST_PARAVIEW)
  add_subdirectory(ParaView)
else ()
  # The README's C++ example against the VTK modules, in a real render window.
  add_executable(TestTetraCastPipeline Cxx/TestTetraCastPipeline.cxx)
  target_link_libraries(TestTetraCastPipeline PRIVATE TetraCast::Filters TetraCast::Rendering
    VTK::IOImage VTK::RenderingOpenGL2 VTK::RenderingCore VTK::RenderingVolume)
  vtk_module_autoinit(TARGETS TestTetraCastPipeline MODULES VTK::RenderingOpenGL2)
  tetracast_xvfb(_tc_xvfb)
  add_test(NAME cxx.TestTetraCastPipeline
    COMMAND ${_tc_xvfb} ${TETRACAST_TIMEOUT} 600
            $<TARGET_FILE:TestTetraCastPipeline> "${PROJECT_SOURCE_DIR}/Testing/Data"
    WORKING_DIRECTORY "${TETRACAST_TEST_OUTPUT}")

  set(_tc_pythonpath "${CMAKE_BINARY_DIR}/${TETRACAST_PYTHON_DESTINATION}")
  set(_tc_env
    "PYTHONPATH=${_tc_pythonpath}"
    "TETRACAST_SOURCE_DIR=${PROJECT_SOURCE_DIR}"
    "TETRACAST_SHARED_DATA=${TETRACAST_SHARED_DATA}"
    "TETRACAST_TEST_OUTPUT=${TETRACAST_TEST_OUTPUT}"
    "PYTHONDONTWRITEBYTECODE=1")
  # One ctest entry per pytest file, so ctest -j and the summary stay informative.
  file(GLOB _tc_pytests CONFIGURE_DEPENDS
    "${PROJECT_SOURCE_DIR}/Filters/Testing/Python/test_*.py"
    "${PROJECT_SOURCE_DIR}/Rendering/Testing/Python/test_*.py"
    "${PROJECT_SOURCE_DIR}/Testing/Python/test_*.py")
  foreach (_tc_pytest IN LISTS _tc_pytests)
    get_filename_component(_tc_name "${_tc_pytest}" NAME_WE)
    tetracast_xvfb(_tc_xvfb)
    add_test(NAME python.${_tc_name}
      COMMAND ${_tc_xvfb} ${TETRACAST_TIMEOUT} 1200 ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider
              "${_tc_pytest}"
      WORKING_DIRECTORY "${TETRACAST_TEST_OUTPUT}")
    set_tests_properties(python.${_tc_name} PROPERTIES ENVIRONMENT "${_tc_env}")
  endforeach ()
endif ()
add_subdirectory(Stability)
