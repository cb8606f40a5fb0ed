#!/usr/bin/env bash
# Fails when a file under a Core/ folder includes a VTK header: the algorithms stay VTK-free
# (the VTK classes convert, call the core and attach results).
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bad=$(grep -rlE '^\s*#\s*include\s*[<"]vtk' "$here"/Filters/Core "$here"/Rendering/Core)
if [ -n "$bad" ]; then
  echo "Core/ files include VTK headers:"; echo "$bad"; exit 1
fi
n=$(find "$here"/Filters/Core "$here"/Rendering/Core -name '*.[ch]*' | wc -l)
echo "ok: $n Core/ files, none includes a VTK header"
