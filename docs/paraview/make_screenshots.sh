#!/usr/bin/env bash
# Screenshots of the ParaView GUI with the TetraCast plugin (docs/paraview/*.png):
#   xvfb-run -a -s '-screen 0 1600x1200x24' docs/paraview/make_screenshots.sh <plugin build dir>
# Needs imagemagick (import, convert) and xdotool (window size without a window manager, scroll).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
build=${1:?plugin build directory}
export TETRACAST_PLUGIN="$build/lib/paraview-5.11/plugins/TetraCast/TetraCast.so"
export TETRACAST_SOURCE_DIR=$(cd "$here/../.." && pwd)
export PYTHONPATH=${TETRACAST_PV_PREFIX:-/opt/tetracast-paraview}/usr/lib/python3/dist-packages
# A private settings folder: no welcome dialog, no user settings.
export HOME=$(mktemp -d)
mkdir -p "$HOME/.config/ParaView"
printf '[General]\nGeneralSettings.ShowWelcomeDialog=0\n' > "$HOME/.config/ParaView/ParaView5.11.0.ini"
tmp=$(mktemp -d)
paraview --script="$here/gui_scene.py" > "$tmp/gui.log" 2>&1 &
pid=$!
sleep 15
for w in $(xdotool search --pid $pid --name "ParaView 5" 2>/dev/null); do
  xdotool windowsize "$w" 1600 1200 windowmove "$w" 0 0 || true
done
sleep 40
import -window root "$tmp/filter.png"
# Scroll the Properties panel down to the representation's "TetraCast Volume" group.
xdotool mousemove 150 1000
for _ in $(seq 1 8); do xdotool click 5; sleep 0.2; done
sleep 3
import -window root "$tmp/volume.png"
kill "$pid"
wait "$pid" 2>/dev/null || true
convert "$tmp/filter.png" -strip "$here/gui_filter_panel.png"
convert "$tmp/volume.png" -strip "$here/gui_tetracast_volume.png"
rm -rf "$tmp" "$HOME"
