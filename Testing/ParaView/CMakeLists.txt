# ParaView flavour: pvbatch (from the private python3-paraview prefix, see
# scripts/install-deps.sh) loads the plugin from the build tree and runs TetraCast proxies.
set(TETRACAST_PV_PREFIX "/opt/tetracast-paraview" CACHE PATH
  "Prefix holding the unpacked python3-paraview")
set(_tc_pvbatch "${TETRACAST_PV_PREFIX}/usr/bin/pvbatch")
set(_tc_plugin "$<TARGET_FILE:TetraCast>")
# ParaView's Python packages, then the plugin build's `tetracast` (ParaView flavour).
set(_tc_pv_pythonpath "${TETRACAST_PV_PREFIX}/usr/lib/python3/dist-packages")
string(APPEND _tc_pv_pythonpath
  ":${CMAKE_BINARY_DIR}/${CMAKE_INSTALL_LIBDIR}/python3/dist-packages")
set(_tc_env
  "PYTHONPATH=${_tc_pv_pythonpath}"
  "TETRACAST_PLUGIN=${_tc_plugin}"
  "TETRACAST_SOURCE_DIR=${PROJECT_SOURCE_DIR}"
  "TETRACAST_SHARED_DATA=${TETRACAST_SHARED_DATA}"
  "TETRACAST_TEST_OUTPUT=${TETRACAST_TEST_OUTPUT}"
  "PYTHONDONTWRITEBYTECODE=1")
file(GLOB _tc_pvtests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/pvbatch_*.py")
foreach (_tc_pvtest IN LISTS _tc_pvtests)
  get_filename_component(_tc_name "${_tc_pvtest}" NAME_WE)
  tetracast_xvfb(_tc_xvfb)
  add_test(NAME paraview.${_tc_name}
    COMMAND ${_tc_xvfb} ${TETRACAST_TIMEOUT} 900 "${_tc_pvbatch}" --force-offscreen-rendering "${_tc_pvtest}"
    WORKING_DIRECTORY "${TETRACAST_TEST_OUTPUT}")
  set_tests_properties(paraview.${_tc_name} PROPERTIES ENVIRONMENT "${_tc_env}")
endforeach ()

# The same scenes on two MPI ranks, composited by ParaView and compared with the one-rank
# baselines (see mpi_representation.py for the tolerances). xvfb-run stays outside mpirun so
# that both ranks share one X server; every command has a timeout. --disable-xdisplay-test skips
# ParaView's per-rank X/OpenGL probe, which on a loaded machine occasionally fails on one rank and
# would silently turn off parallel rendering.
find_program(TETRACAST_MPIRUN NAMES mpirun mpiexec)
if (TETRACAST_MPIRUN)
  tetracast_xvfb(_tc_xvfb)
  add_test(NAME paraview.mpi_representation
    COMMAND ${_tc_xvfb} ${TETRACAST_TIMEOUT} 900 "${TETRACAST_MPIRUN}" --allow-run-as-root --oversubscribe
            -np 2 "${_tc_pvbatch}" --force-offscreen-rendering --disable-xdisplay-test
            "${CMAKE_CURRENT_SOURCE_DIR}/mpi_representation.py"
    WORKING_DIRECTORY "${TETRACAST_TEST_OUTPUT}")
  set_tests_properties(paraview.mpi_representation PROPERTIES
    ENVIRONMENT "${_tc_env};TETRACAST_MPI_RANKS=2"
    PROCESSORS 2)
endif ()
