#!/usr/bin/env bash
# Runs a test command that starts its own X server (xvfb-run ...) and runs it once more, at most
# twice, when it failed because the X server could not be reached: VTK's and ParaView's "bad X
# server connection" / "cannot open display", an X server that did not come up on a loaded
# machine. Seen once in a CI run (pvbatch aborted at its first window, 3 s in). Any other
# failure, an assertion above all, is returned at once; the output of every attempt is printed.
set -u
log="$(mktemp "${TMPDIR:-/tmp}/tetracast-xvfb.XXXXXX")"
trap 'rm -f "$log"' EXIT
for attempt in 1 2 3; do
  "$@" 2>&1 | tee "$log"
  status=${PIPESTATUS[0]}
  if [ "$status" -eq 0 ]; then
    exit 0
  fi
  if ! grep -qiE "bad X server connection|cannot open display|can't open display" "$log"; then
    exit "$status"
  fi
  echo "xvfb_retry.sh: attempt $attempt lost its X server (status $status); retrying" >&2
  sleep 2
done
exit "$status"
