#!/usr/bin/env bash
# Configure and build TetraCast. Usage: scripts/build.sh [vtk|paraview|all] (default all).
#   build/vtk       VTK 9.1 modules + Python package `tetracast`
#   build/paraview  ParaView 5.11 plugin `TetraCast` (needs scripts/install-deps.sh's prefix)
# Environment: TETRACAST_BUILD_DIR (default <source>/build), TETRACAST_JOBS (default nproc).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
which="${1:-all}"
build_root="${TETRACAST_BUILD_DIR:-$here/build}"
jobs="${TETRACAST_JOBS:-$(nproc)}"
pv_prefix="${TETRACAST_PV_PREFIX:-/opt/tetracast-paraview}"
generator=()
command -v ninja >/dev/null 2>&1 && generator=(-G Ninja)

configure_and_build() {
  local dir="$1"; shift
  if [ ! -f "$dir/CMakeCache.txt" ]; then
    cmake -S "$here" -B "$dir" "${generator[@]}" -DCMAKE_BUILD_TYPE=Release "$@"
  fi
  cmake --build "$dir" -j "$jobs"
}

case "$which" in
  vtk|all) echo "[build] VTK flavour -> $build_root/vtk"
           configure_and_build "$build_root/vtk" -DTETRACAST_PARAVIEW=OFF ;;&
  paraview|all) echo "[build] ParaView flavour -> $build_root/paraview"
           configure_and_build "$build_root/paraview" -DTETRACAST_PARAVIEW=ON \
             -DTETRACAST_PV_PREFIX="$pv_prefix" \
             -DParaView_DIR="$pv_prefix/usr/lib/x86_64-linux-gnu/cmake/paraview-5.11" ;;
  vtk|paraview|all) ;;
  *) echo "usage: $0 [vtk|paraview|all]" >&2; exit 2 ;;
esac
