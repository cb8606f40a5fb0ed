#!/usr/bin/env bash
# Installs a build tree into a temporary prefix and checks that /usr/bin/python3 imports
# tetracast from it (wrapped classes, their base classes, the bundled data) and that
# find_package(TetraCast) works for a C++ project. Usage: check-install.sh BUILD_DIR
set -euo pipefail
build="$1"
prefix=$(mktemp -d)
trap 'rm -rf "$prefix"' EXIT
cmake --install "$build" --prefix "$prefix" >/dev/null
cd "$prefix"
PYTHONPATH="$prefix/lib/python3/dist-packages" /usr/bin/python3 - <<'PY'
import os
import tetracast
from vtkmodules.vtkCommonExecutionModel import vtkUnstructuredGridAlgorithm
from vtkmodules.vtkRenderingVolume import vtkUnstructuredGridVolumeMapper
assert tetracast.__file__.startswith(os.getcwd()), tetracast.__file__
assert issubclass(tetracast.vtkAdaptiveTetrahedralReduction, vtkUnstructuredGridAlgorithm)
assert issubclass(tetracast.vtkTetraRayCastMapper, vtkUnstructuredGridVolumeMapper)
from tetracast import data
img = data.load("headsq")
assert img.GetDimensions() == (64, 64, 93)
print("ok: import from", os.path.dirname(tetracast.__file__))
PY
mkdir -p "$prefix/consumer"
cat > "$prefix/consumer/CMakeLists.txt" <<'CM'
cmake_minimum_required(VERSION 3.16)
project(Consumer C CXX) # VTK's package looks for X11 and GLEW, which needs C
find_package(TetraCast REQUIRED)
add_executable(consumer main.cxx)
target_link_libraries(consumer PRIVATE TetraCast::Filters TetraCast::Rendering)
CM
cat > "$prefix/consumer/main.cxx" <<'CX'
#include "vtkAdaptiveTetrahedralReduction.h"
#include "vtkNew.h"
#include "vtkTetraRayCastMapper.h"
int main()
{
  vtkNew<vtkAdaptiveTetrahedralReduction> reduce;
  vtkNew<vtkTetraRayCastMapper> mapper;
  mapper->SetInputConnection(reduce->GetOutputPort());
  return reduce->GetTargetNumberOfTetrahedra() == 0 ? 0 : 1;
}
CX
cmake -S "$prefix/consumer" -B "$prefix/consumer/build" -DTetraCast_DIR="$prefix/lib/cmake/TetraCast" >/dev/null
cmake --build "$prefix/consumer/build" >/dev/null
LD_LIBRARY_PATH="$prefix/lib" "$prefix/consumer/build/consumer"
echo "ok: find_package(TetraCast) builds and runs a consumer"
