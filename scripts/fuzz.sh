#!/usr/bin/env bash
# Builds the libFuzzer targets (fuzz/) with clang, AddressSanitizer and
# UndefinedBehaviorSanitizer in build-fuzz/, and runs each for SECONDS:
#
#   scripts/fuzz.sh [SECONDS]     # default 60 per target
#
# Each target starts from its seed corpus in fuzz/corpus/TARGET (new inputs
# go to a temporary directory, the repository's corpus is only read). A crash,
# a hang (10 s per input), a leak or a sanitizer report stops it: the input
# is kept as build-fuzz/crashes/TARGET-*, and the script fails. The last
# lines give each target's executions and coverage. The mutations follow
# libFuzzer's seed KNOTCAST_FUZZ_RANDOM_SEED (default 1), so a run repeats the
# first executions of every longer run with the same seed.
set -Eeuo pipefail

seconds="${1:-60}"
[[ "$seconds" =~ ^[0-9]+$ ]] && ((seconds > 0)) || { echo "usage: scripts/fuzz.sh [SECONDS]" >&2; exit 2; }

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$root/build-fuzz"
sanitize="-g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=undefined"
CC=clang CXX=clang++ CFLAGS="$sanitize" CXXFLAGS="$sanitize -fsanitize=fuzzer-no-link" \
  KNOTCAST_BUILD_DIR=build-fuzz \
  KNOTCAST_CMAKE_ARGS="-DKNOTCAST_BUILD_FUZZERS=ON -DKNOTCAST_BUILD_TESTS=OFF -DKNOTCAST_BUILD_DEMOS=OFF -DKNOTCAST_BUILD_BENCH=OFF" \
  "$root/scripts/setup.sh"

mkdir -p "$build/crashes"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
summary=()
status=0
for target in container_decoder_fuzzer packet_fuzzer datagram_fuzzer; do
  mkdir -p "$work/$target"
  log="$build/$target.log"
  echo "fuzz.sh: $target for $seconds s"
  if ASAN_OPTIONS="${ASAN_OPTIONS:-quarantine_size_mb=16}" \
      "$build/bin/$target" -seed="${KNOTCAST_FUZZ_RANDOM_SEED:-1}" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2560 -max_len=65536 \
      -print_final_stats=1 -artifact_prefix="$build/crashes/$target-" \
      "$work/$target" "$root/fuzz/corpus/$target" >"$log" 2>&1; then
    result="ok"
  else
    result="FAILED (see $log and $build/crashes)"
    status=1
    tail -n 40 "$log" >&2
  fi
  runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
  cov=$(grep -o 'cov: [0-9]* ft: [0-9]*' "$log" | tail -n 1 || echo "cov: ?")
  summary+=("fuzz.sh: $target: $result, $runs executions, $cov, corpus $(find "$work/$target" "$root/fuzz/corpus/$target" -type f | wc -l) inputs")
done
printf '%s\n' "${summary[@]}"
exit "$status"
