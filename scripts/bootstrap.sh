#!/usr/bin/env bash
# The first command on a new machine: install every dependency, build both flavours (VTK
# modules + Python package, ParaView plugin) and run the main job on bundled real data (reduce
# the CT head to an adaptive tetrahedral grid and ray cast it), writing tetracast-demo/demo.png.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build_root="${TETRACAST_BUILD_DIR:-$here/build}"
bash "$here/scripts/install-deps.sh"
bash "$here/scripts/build.sh" all
echo "[bootstrap] main job: python3 -m tetracast demo"
PYTHONPATH="$build_root/vtk/lib/python3/dist-packages${PYTHONPATH:+:$PYTHONPATH}" \
  /usr/bin/python3 -m tetracast demo --output "${TETRACAST_DEMO_OUTPUT:-$here/tetracast-demo}" "$@"
