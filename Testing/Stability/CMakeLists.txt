# Stability suite (issue 7): VTK-free C++ cases, Python cases through VTK, libFuzzer targets.
# Included from Testing/CMakeLists.txt (add_subdirectory(Stability)), which defines
# TETRACAST_TIMEOUT, TETRACAST_XVFB_RUN, TETRACAST_TEST_OUTPUT and the core libraries.

if (NOT TETRACAST_PARAVIEW) # VTK-free: runs once, in the VTK flavour
  add_executable(TestStability TestStability.cxx)
  target_link_libraries(TestStability PRIVATE TetraCastFiltersCore TetraCastRenderingCore)
  target_include_directories(TestStability PRIVATE
    "${CMAKE_CURRENT_SOURCE_DIR}" "${PROJECT_SOURCE_DIR}/Rendering/Testing/Cxx"
    "${PROJECT_SOURCE_DIR}/Filters/Testing/Cxx")
  # Every case must pass. (Until the ray-caster bugs R2-R4 of docs/STABILITY.md were fixed,
  # their cases ran as an expected-failure test; a case that finds a new bug goes into its own
  # WILL_FAIL test the same way, with --only NAME, and moves back here with the fix.)
  add_test(NAME stability.TestStability
    COMMAND ${TETRACAST_TIMEOUT} 300 $<TARGET_FILE:TestStability>
            --json "${TETRACAST_TEST_OUTPUT}/stability.json"
    WORKING_DIRECTORY "${TETRACAST_TEST_OUTPUT}")
endif ()

# libFuzzer targets: only with Clang (TETRACAST_FUZZ=ON). CI builds with g++, so the short
# fuzz ctest below compiles them with clang++ directly through run_fuzz.sh instead.
option(TETRACAST_FUZZ "Build the libFuzzer targets of the stability suite (Clang only)" OFF)
if (TETRACAST_FUZZ)
  if (NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "TETRACAST_FUZZ needs Clang (configure with CMAKE_CXX_COMPILER=clang++)")
  endif ()
  set(_tc_fuzz_flags -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)
  foreach (_tc_core IN ITEMS Filters Rendering)
    file(GLOB _tc_src CONFIGURE_DEPENDS "${PROJECT_SOURCE_DIR}/${_tc_core}/Core/*.cxx")
    list(FILTER _tc_src EXCLUDE REGEX "ImageCompare\\.cxx$")
    add_library(TetraCastFuzz${_tc_core}Core STATIC ${_tc_src})
    target_include_directories(TetraCastFuzz${_tc_core}Core PUBLIC
      "${PROJECT_SOURCE_DIR}/${_tc_core}/Core")
    target_compile_options(TetraCastFuzz${_tc_core}Core PRIVATE
      -fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined)
    target_link_options(TetraCastFuzz${_tc_core}Core PUBLIC -fsanitize=address,undefined)
  endforeach ()
  target_link_libraries(TetraCastFuzzFiltersCore PUBLIC TetGen::TetGen)
  target_link_libraries(TetraCastFuzzRenderingCore PUBLIC Threads::Threads)
  add_executable(FuzzTetraRayCaster FuzzTetraRayCaster.cxx)
  target_link_libraries(FuzzTetraRayCaster PRIVATE TetraCastFuzzRenderingCore)
  add_executable(FuzzAdaptiveReduction FuzzAdaptiveReduction.cxx)
  target_link_libraries(FuzzAdaptiveReduction PRIVATE TetraCastFuzzFiltersCore)
  foreach (_tc_fuzz IN ITEMS FuzzTetraRayCaster FuzzAdaptiveReduction)
    target_compile_options(${_tc_fuzz} PRIVATE ${_tc_fuzz_flags})
    target_link_options(${_tc_fuzz} PRIVATE ${_tc_fuzz_flags})
  endforeach ()
endif ()

if (NOT TETRACAST_PARAVIEW)
  # Short fuzz run (10 s per target; objects cached in the build tree). Skipped (77) without a
  # clang that links libFuzzer. Longer on demand: Testing/Stability/run_fuzz.sh 600
  set(TETRACAST_FUZZ_SECONDS 10 CACHE STRING "Seconds per fuzz target in the fuzz.short test")
  add_test(NAME fuzz.short
    COMMAND ${TETRACAST_TIMEOUT} 600 bash "${CMAKE_CURRENT_SOURCE_DIR}/run_fuzz.sh"
            ${TETRACAST_FUZZ_SECONDS} "${CMAKE_BINARY_DIR}/Testing/Fuzz")
  set_tests_properties(fuzz.short PROPERTIES SKIP_RETURN_CODE 77)

  tetracast_xvfb(_tc_xvfb)
  add_test(NAME python.test_stability_vtk
    COMMAND ${_tc_xvfb} ${TETRACAST_TIMEOUT} 600 ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider
            "${CMAKE_CURRENT_SOURCE_DIR}/test_stability_vtk.py"
    WORKING_DIRECTORY "${TETRACAST_TEST_OUTPUT}")
  set_tests_properties(python.test_stability_vtk PROPERTIES ENVIRONMENT
    "PYTHONPATH=${CMAKE_BINARY_DIR}/${TETRACAST_PYTHON_DESTINATION};TETRACAST_TEST_OUTPUT=${TETRACAST_TEST_OUTPUT};PYTHONDONTWRITEBYTECODE=1")
endif ()
