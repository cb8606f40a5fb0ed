#!/bin/bash
# Builds the two libFuzzer targets of the stability suite with clang++ (ASan + UBSan + libFuzzer;
# the sources are VTK-free) and runs each for N seconds. Fails on any crash or violated
# invariant; the reproducer (crash-*) stays in the work directory.
#
#   Testing/Stability/run_fuzz.sh [seconds] [work-dir]
#
# seconds: per target (default 20). work-dir: build/corpus folder (default: a fresh temp dir);
# objects are rebuilt only when a source is newer. CLANGXX picks the compiler (default
# clang++-14, then clang++). Exit 77 (ctest SKIP) when no clang with libFuzzer is available.
set -u
secs="${1:-20}"
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
work="${2:-$(mktemp -d /tmp/tetracast-fuzz.XXXXXX)}"
mkdir -p "$work"
cxx="${CLANGXX:-}"
if [ -z "$cxx" ]; then
  for c in clang++-14 clang++; do
    if command -v "$c" >/dev/null 2>&1; then cxx="$c"; break; fi
  done
fi
if [ -z "$cxx" ]; then
  echo "run_fuzz.sh: no clang++ found: skipped"
  exit 77
fi
flags=(-std=c++17 -O1 -g -fno-omit-frame-pointer -fsanitize=fuzzer-no-link,address,undefined
       -fno-sanitize-recover=undefined -DTETLIBRARY)
if ! echo 'extern "C" int LLVMFuzzerTestOneInput(const unsigned char*, unsigned long){return 0;}' \
    | "$cxx" -x c++ - -fsanitize=fuzzer -o "$work/probe" 2>/dev/null; then
  echo "run_fuzz.sh: $cxx cannot link libFuzzer (install libclang-rt-14-dev): skipped"
  exit 77
fi

build() { # out-object source include-dirs...
  local out="$1" src="$2"; shift 2
  if [ ! "$out" -nt "$src" ] || [ "$(find "$(dirname "$src")" -name '*.h' -newer "$out" | head -1)" ]; then
    "$cxx" "${flags[@]}" "$@" -c "$src" -o "$out" || return 1
  fi
}

pids=()
objs_r=() objs_f=()
for src in "$root"/Rendering/Core/*.cxx; do
  case "$src" in *ImageCompare.cxx) continue ;; esac   # needs OpenImageIO, not the fuzzers
  o="$work/r_$(basename "$src" .cxx).o"; objs_r+=("$o")
  build "$o" "$src" -I"$root/Rendering/Core" & pids+=($!)
done
for src in "$root"/Filters/Core/*.cxx; do
  o="$work/f_$(basename "$src" .cxx).o"; objs_f+=("$o")
  build "$o" "$src" -I"$root/Filters/Core" & pids+=($!)
done
ok=1
for p in "${pids[@]}"; do wait "$p" || ok=0; done
[ $ok = 1 ] || { echo "run_fuzz.sh: compiling the cores failed"; exit 1; }
"$cxx" "${flags[@]/fuzzer-no-link/fuzzer}" -I"$root/Rendering/Core" \
  "$here/FuzzTetraRayCaster.cxx" "${objs_r[@]}" -lpthread -o "$work/FuzzTetraRayCaster" || exit 1
"$cxx" "${flags[@]/fuzzer-no-link/fuzzer}" -I"$root/Filters/Core" \
  "$here/FuzzAdaptiveReduction.cxx" "${objs_f[@]}" -ltet -lpthread -o "$work/FuzzAdaptiveReduction" || exit 1

status=0
for target in FuzzTetraRayCaster FuzzAdaptiveReduction; do
  mkdir -p "$work/corpus-$target"
  echo "== $target for ${secs} s (work dir $work)"
  ( cd "$work" && UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
      ASAN_OPTIONS=detect_leaks=1:abort_on_error=0 \
      "./$target" -max_total_time="$secs" -max_len=512 -timeout=10 -rss_limit_mb=2048 \
      -print_final_stats=1 "corpus-$target" 2>&1 | grep -v "^#[0-9]" | tail -n 40 )
  rc=${PIPESTATUS[0]}
  if [ "$rc" != 0 ]; then
    echo "== $target FAILED (exit $rc); reproducer: $(ls "$work"/crash-* "$work"/timeout-* "$work"/oom-* 2>/dev/null | tail -1)"
    status=1
  fi
done
exit $status
