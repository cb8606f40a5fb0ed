#!/usr/bin/env bash
# Install every system dependency of TetraCast on Debian 12, idempotently.
#
#  * Debian packages (VTK 9.1 + its Python bindings, ParaView 5.11 + dev files, TetGen,
#    OpenImageIO, Xvfb + Mesa, MPI, Python test packages) through apt-get, only when one is
#    missing, so a second run takes about a second.
#  * python3-paraview conflicts with python3-vtk9 in Debian, yet the plugin build and
#    pvpython/pvbatch need it. It is unpacked (not installed) into a private prefix,
#    ${TETRACAST_PV_PREFIX:-/opt/tetracast-paraview}, whose usr/ mirrors the system's by
#    symlinks, so ParaView's CMake package finds its hierarchy files there and both the VTK and
#    the ParaView flavour of TetraCast build on one machine. scripts/env.sh's tc_pvbatch /
#    tc_pvpython run ParaView's interpreters with that prefix's Python path.
#  * With --report-data (or TETRACAST_REPORT_DATA=1) also mricron-data (16 MB download), whose
#    Colin27 MRI template is the report's large real input (`report --input colin27`); nothing
#    else needs it.
set -euo pipefail

PV_PREFIX="${TETRACAST_PV_PREFIX:-/opt/tetracast-paraview}"
PACKAGES=(
  build-essential cmake ninja-build pkg-config
  libvtk9-dev python3-vtk9
  paraview paraview-dev
  libtet1.5-dev
  libopenimageio-dev openimageio-tools
  xvfb xauth libgl1-mesa-dri mesa-utils
  openmpi-bin libopenmpi-dev
  python3-pytest python3-numpy python3-matplotlib
  imagemagick x11-apps xdotool   # docs/paraview/make_screenshots.sh (GUI screenshots)
)
if [ "${1:-}" = "--report-data" ] || [ "${TETRACAST_REPORT_DATA:-0}" = 1 ]; then
  PACKAGES+=(mricron-data)   # /usr/share/mricron/templates/ch2.nii.gz: report --input colin27
fi

say() { printf '[install-deps] %s\n' "$*"; }

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  SUDO="sudo"
fi

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ "${#missing[@]}" -gt 0 ]; then
  say "installing ${#missing[@]} missing Debian packages: ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
    "${missing[@]}" >/tmp/tetracast-apt.log 2>&1 || {
    tail -n 30 /tmp/tetracast-apt.log
    say "apt-get install failed (log: /tmp/tetracast-apt.log)"
    exit 1
  }
else
  say "all ${#PACKAGES[@]} Debian packages already installed"
fi

# mirror SRC DST [DEPTH]: symlink every entry of SRC that DST lacks, descending (at most DEPTH
# levels) where both hold a directory. The unpacked python3-paraview files stay real; everything
# else points to /usr.
mirror() {
  local src="$1" dst="$2" depth="${3:-8}" e name
  for e in "$src"/* ; do
    [ -e "$e" ] || [ -L "$e" ] || continue
    name="${e##*/}"
    # The prefix's Python packages stay exactly python3-paraview's: mixing in the system's
    # VTK 9.1 modules (same names, other suffix) would load them into ParaView.
    [ "$name" = python3 ] && [ -d "$dst/$name" ] && continue
    if [ ! -e "$dst/$name" ] && [ ! -L "$dst/$name" ]; then
      ln -s "$e" "$dst/$name"
    elif [ "$depth" -gt 0 ] && [ -d "$dst/$name" ] && [ ! -L "$dst/$name" ] && [ -d "$e" ] \
      && [ ! -L "$e" ]; then
      mirror "$e" "$dst/$name" $((depth - 1))
    fi
  done
}

pv_version=$(dpkg-query -W -f='${Version}' paraview)
stamp="$PV_PREFIX/.tetracast-python3-paraview-$pv_version-2"
if [ -f "$stamp" ]; then
  say "private ParaView Python prefix ready: $PV_PREFIX"
else
  say "unpacking python3-paraview $pv_version into the private prefix $PV_PREFIX"
  tmp=$(mktemp -d)
  chmod 755 "$tmp"
  (cd "$tmp" && apt-get download -qq "python3-paraview=$pv_version" 2>/dev/null) || {
    $SUDO apt-get update -qq
    (cd "$tmp" && apt-get download -qq "python3-paraview=$pv_version")
  }
  $SUDO rm -rf "$PV_PREFIX"
  $SUDO mkdir -p "$PV_PREFIX"
  $SUDO dpkg -x "$tmp"/python3-paraview_*.deb "$PV_PREFIX"
  rm -rf "$tmp"
  for d in bin lib include share; do
    $SUDO mkdir -p "$PV_PREFIX/usr/$d"
  done
  # ParaView's CMake files take their import prefix from their own folder unless its real path
  # is the system one: the folder must be a real copy for the prefix's hierarchy files and
  # Python modules to be used. The files themselves are small (3 MB).
  $SUDO mkdir -p "$PV_PREFIX/usr/lib/x86_64-linux-gnu/cmake"
  $SUDO cp -a /usr/lib/x86_64-linux-gnu/cmake/paraview-5.11 "$PV_PREFIX/usr/lib/x86_64-linux-gnu/cmake/"
  mirror /usr/bin "$PV_PREFIX/usr/bin"
  mirror /usr/lib "$PV_PREFIX/usr/lib"
  mirror /usr/include "$PV_PREFIX/usr/include"
  mirror /usr/share "$PV_PREFIX/usr/share" 0 # doc/, man/: no need to descend
  $SUDO touch "$stamp"
fi

# Sanity: what the two builds need is there.
for f in /usr/include/tetgen.h /usr/lib/x86_64-linux-gnu/cmake/vtk-9.1/vtk-config.cmake \
  "$PV_PREFIX/usr/lib/x86_64-linux-gnu/cmake/paraview-5.11/paraview-config.cmake" \
  "$PV_PREFIX/usr/lib/python3/dist-packages/paraview/simple.py"; do
  [ -e "$f" ] || { say "missing after install: $f"; exit 1; }
done
/usr/bin/python3 -c "import vtkmodules.vtkRenderingCore" || { say "python3-vtk9 unusable"; exit 1; }
say "done"
