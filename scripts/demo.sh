#!/usr/bin/env bash
# Builds knotcast (scripts/setup.sh) and runs the sender + receiver demo:
#
#   scripts/demo.sh [INPUT] [--kbps N] [--knots N] [--out DIR] ...
#
# Arguments go to `knotcast demo` unchanged (see `build/bin/knotcast demo --help`);
# with no INPUT it uses Megamind.avi from Debian's opencv-doc. It runs in the
# caller's directory, so relative paths and the default output folder
# (knotcast-demo/) are where the caller is.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup.sh"
bin="$root/${KNOTCAST_BUILD_DIR:-build}/bin/knotcast"
[[ -x "$bin" ]] || { echo "demo.sh: error: $bin was not built (is KNOTCAST_BUILD_DEMOS off?)" >&2; exit 1; }
exec "$bin" demo "$@"
