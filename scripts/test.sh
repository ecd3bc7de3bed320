#!/usr/bin/env bash
# Builds knotcast (scripts/setup.sh) and runs its whole test suite with CTest:
#
#   scripts/test.sh              # every test
#   scripts/test.sh -R REGEX     # only the tests whose name matches REGEX
#
# The last lines are CTest's own summary; the exit status is CTest's.
set -euo pipefail

usage() { echo "usage: scripts/test.sh [-R REGEX]" >&2; exit 2; }

ctest_filter=()
while (($# > 0)); do
  case "$1" in
    -R)
      (($# >= 2)) || usage
      ctest_filter=(-R "$2")
      shift 2
      ;;
    -h | --help)
      echo "usage: scripts/test.sh [-R REGEX]"
      exit 0
      ;;
    *)
      echo "test.sh: error: unknown argument '$1'" >&2
      usage
      ;;
  esac
done

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup.sh"
cd "$root"
build_dir="${KNOTCAST_BUILD_DIR:-build}"
echo "test.sh: running ctest in $root/$build_dir"
exec ctest --test-dir "$build_dir" --output-on-failure -j"$(nproc)" "${ctest_filter[@]}"
