#!/usr/bin/env bash
# Makes a Debian 12 machine able to build knotcast and builds it (Release).
#
#   scripts/setup.sh            # from anywhere; works in the repository root
#
# 1. Installs whichever of the Debian packages below are missing. A machine
#    that has them all does no apt work at all; otherwise `apt-get update`
#    runs once, then one non-interactive install. Root installs directly;
#    anyone else needs sudo.
# 2. cmake -S . -B build -DCMAKE_BUILD_TYPE=Release && cmake --build build
#
# Environment (all optional):
#   KNOTCAST_BUILD_DIR   build directory, relative to the repository root (default: build)
#   KNOTCAST_CMAKE_ARGS  extra configure arguments, split on spaces, e.g. "-DKNOTCAST_BUILD_TESTS=OFF"
#   KNOTCAST_JOBS        parallel build jobs (default: nproc)
#
# scripts/demo.sh and scripts/test.sh run this first.
set -Eeuo pipefail

readonly KNOTCAST_PACKAGES=(
  build-essential cmake pkg-config
  libopencv-dev opencv-data opencv-doc
  libeigen3-dev libasio-dev
  protobuf-compiler libprotobuf-dev
  libaom-dev libwebp-dev
  nlohmann-json3-dev
  libsodium-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  clang libclang-rt-14-dev
  ffmpeg
)

_setup_die() {
  echo "setup.sh: error: $*" >&2
  exit 1
}

# Any command that fails unexpectedly says where, instead of dying silently.
# shellcheck disable=SC2154  # rc is assigned inside the trap string
trap 'rc=$?; echo "setup.sh: error: command failed (exit $rc) at line $LINENO: $BASH_COMMAND" >&2' ERR

_setup_missing_packages() {
  local pkg status
  for pkg in "${KNOTCAST_PACKAGES[@]}"; do
    # Prints nothing useful (and fails) for a package dpkg has never heard of.
    status=$(dpkg-query -W -f='${db:Status-Status}' "$pkg" 2>/dev/null || true)
    [[ "$status" == "installed" ]] || echo "$pkg"
  done
}

_setup_install_packages() {
  command -v dpkg-query >/dev/null 2>&1 || _setup_die "dpkg-query not found: this script expects Debian 12 (bookworm)"
  local missing
  mapfile -t missing < <(_setup_missing_packages)
  if ((${#missing[@]} == 0)); then
    echo "setup.sh: all ${#KNOTCAST_PACKAGES[@]} Debian packages present"
    return 0
  fi
  echo "setup.sh: installing missing Debian packages: ${missing[*]}"

  local -a as_root=()
  if [[ "$(id -u)" -ne 0 ]]; then
    command -v sudo >/dev/null 2>&1 ||
      _setup_die "not root and sudo not found; install as root: apt-get install ${missing[*]}"
    as_root=(sudo)
  fi
  "${as_root[@]}" apt-get update ||
    _setup_die "apt-get update failed (no network to Debian's mirrors?)"
  "${as_root[@]}" env DEBIAN_FRONTEND=noninteractive \
    apt-get install -y --no-install-recommends "${missing[@]}" </dev/null ||
    _setup_die "apt-get install failed for: ${missing[*]}"

  mapfile -t missing < <(_setup_missing_packages)
  ((${#missing[@]} == 0)) || _setup_die "still missing after apt-get install: ${missing[*]}"
}

_setup_build() {
  local root build_dir jobs
  root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
  build_dir="${KNOTCAST_BUILD_DIR:-build}"
  jobs="${KNOTCAST_JOBS:-$(nproc)}"
  local -a extra=()
  # Word splitting is the point: several -D options in one variable.
  # shellcheck disable=SC2206
  if [[ -n "${KNOTCAST_CMAKE_ARGS:-}" ]]; then extra=(${KNOTCAST_CMAKE_ARGS}); fi

  cd "$root"
  echo "setup.sh: configuring $root/$build_dir"
  cmake -S . -B "$build_dir" -DCMAKE_BUILD_TYPE=Release "${extra[@]}" ||
    _setup_die "cmake configure failed (see the messages above)"
  echo "setup.sh: building with $jobs jobs"
  cmake --build "$build_dir" -j"$jobs" ||
    _setup_die "build failed (see the compiler messages above)"
  echo "setup.sh: build ready in $root/$build_dir"
}

_setup_install_packages
_setup_build
