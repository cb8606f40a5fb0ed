#!/usr/bin/env bash
# Run every TetraCast test on this machine: installs what is missing (quick when all is there),
# builds both flavours if needed, then runs ctest in each. Exit status: non-zero if any failed.
# Environment: TETRACAST_BUILD_DIR (default <source>/build), TETRACAST_CTEST_ARGS (extra args).
set -uo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build_root="${TETRACAST_BUILD_DIR:-$here/build}"
start=$(date +%s)

bash "$here/scripts/install-deps.sh" || exit 1
bash "$here/scripts/build.sh" all || { echo "[test] build failed"; exit 1; }

status=0
for flavour in vtk paraview; do
  echo "[test] ctest: $flavour flavour"
  # shellcheck disable=SC2086
  (cd "$build_root/$flavour" && ctest --output-on-failure --timeout 1800 \
    ${TETRACAST_CTEST_ARGS:-}) || status=1
done
echo "[test] finished in $(( $(date +%s) - start )) s; status $status"
exit $status
