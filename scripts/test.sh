#!/usr/bin/env bash
# Builds knotcast (scripts/setup.sh) and runs its whole test suite with CTest:
#
#   scripts/test.sh              # every test
#   scripts/test.sh -R REGEX     # only the tests whose name matches REGEX
#   scripts/test.sh --sanitize   # the same built in build-sanitize/ with AddressSanitizer,
#                                # UndefinedBehaviorSanitizer and LeakSanitizer: any report fails
#   scripts/test.sh --fuzz [SECONDS]  # then also scripts/fuzz.sh SECONDS (default 60) per fuzz target
#
# The last lines are CTest's own summary; the exit status is CTest's.
set -euo pipefail

usage() { echo "usage: scripts/test.sh [-R REGEX] [--sanitize] [--fuzz [SECONDS]]" >&2; exit 2; }

ctest_filter=()
sanitize=0
fuzz_seconds=0
while (($# > 0)); do
  case "$1" in
    -R)
      (($# >= 2)) || usage
      ctest_filter=(-R "$2")
      shift 2
      ;;
    --sanitize)
      sanitize=1
      shift
      ;;
    --fuzz)
      fuzz_seconds=60
      shift
      if (($# > 0)) && [[ "$1" =~ ^[0-9]+$ ]]; then
        fuzz_seconds="$1"
        shift
      fi
      ;;
    -h | --help)
      echo "usage: scripts/test.sh [-R REGEX] [--sanitize] [--fuzz [SECONDS]]"
      exit 0
      ;;
    *)
      echo "test.sh: error: unknown argument '$1'" >&2
      usage
      ;;
  esac
done

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if ((sanitize)); then
  # -O1 and line tables only (-g1), as AddressSanitizer advises: the suite
  # builds in 40 % of the time Release's -O3 with -g takes and runs 10 %
  # slower; NDEBUG as in Release.
  flags="-O1 -g1 -DNDEBUG -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"
  export CFLAGS="$flags" CXXFLAGS="$flags" LDFLAGS="-fsanitize=address,undefined"
  export KNOTCAST_BUILD_DIR=build-sanitize
  export KNOTCAST_CMAKE_ARGS="-DCMAKE_BUILD_TYPE=Sanitize -DKNOTCAST_BUILD_BENCH=OFF ${KNOTCAST_CMAKE_ARGS:-}"
  export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1:strict_string_checks=1${ASAN_OPTIONS:+:$ASAN_OPTIONS}"
  export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1${UBSAN_OPTIONS:+:$UBSAN_OPTIONS}"
fi
"$root/scripts/setup.sh"
cd "$root"
build_dir="${KNOTCAST_BUILD_DIR:-build}"
echo "test.sh: set-up and build took ${SECONDS} s; running ctest in $root/$build_dir"
if ((fuzz_seconds == 0)); then
  exec ctest --test-dir "$build_dir" --output-on-failure -j"$(nproc)" "${ctest_filter[@]}"
fi
ctest_status=0
ctest --test-dir "$build_dir" --output-on-failure -j"$(nproc)" "${ctest_filter[@]}" || ctest_status=$?
echo "test.sh: ctest done after ${SECONDS} s"
fuzz_status=0
(unset CFLAGS CXXFLAGS LDFLAGS KNOTCAST_BUILD_DIR KNOTCAST_CMAKE_ARGS; "$root/scripts/fuzz.sh" "$fuzz_seconds") || fuzz_status=$?
echo "test.sh: ctest exit $ctest_status, fuzz.sh exit $fuzz_status, ${SECONDS} s in all"
((ctest_status == 0 && fuzz_status == 0))
