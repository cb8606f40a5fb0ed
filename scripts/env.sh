# Source this file to use the build tree from a shell:
#   . scripts/env.sh     then   python3 -m tetracast --help   /   pvbatch script.py
# It puts the VTK flavour's Python package on PYTHONPATH for /usr/bin/python3, and defines
# tc_pvbatch / tc_pvpython running ParaView's interpreters from the private prefix with the
# TetraCast plugin of the ParaView build on PV_PLUGIN_PATH (loaded at start: no LoadPlugin
# needed) and that build's Python package on PYTHONPATH (`import tetracast` inside them).
_tc_here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_tc_build="${TETRACAST_BUILD_DIR:-$_tc_here/build}"
_tc_pv="${TETRACAST_PV_PREFIX:-/opt/tetracast-paraview}"
export PYTHONPATH="$_tc_build/vtk/lib/python3/dist-packages${PYTHONPATH:+:$PYTHONPATH}"
alias python3=/usr/bin/python3
tc_pvbatch() {
  PYTHONPATH="$_tc_pv/usr/lib/python3/dist-packages:$_tc_build/paraview/lib/python3/dist-packages" \
  PV_PLUGIN_PATH="$_tc_build/paraview/lib/paraview-5.11/plugins/TetraCast" \
    "$_tc_pv/usr/bin/pvbatch" "$@"
}
tc_pvpython() {
  PYTHONPATH="$_tc_pv/usr/lib/python3/dist-packages:$_tc_build/paraview/lib/python3/dist-packages" \
  PV_PLUGIN_PATH="$_tc_build/paraview/lib/paraview-5.11/plugins/TetraCast" \
    "$_tc_pv/usr/bin/pvpython" "$@"
}
