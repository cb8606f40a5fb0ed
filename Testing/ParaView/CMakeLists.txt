# ParaView flavour: pvbatch (from the private python3-paraview prefix, see
# scripts/install-deps.sh) loads the plugin from the build tree and runs TetraCast proxies.
set(TETRACAST_PV_PREFIX "/opt/tetracast-paraview" CACHE PATH
  "Prefix holding the unpacked python3-paraview")
set(_tc_pvbatch "${TETRACAST_PV_PREFIX}/usr/bin/pvbatch")
set(_tc_plugin "$<TARGET_FILE:TetraCast>")
set(_tc_env
  "PYTHONPATH=${TETRACAST_PV_PREFIX}/usr/lib/python3/dist-packages"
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
