#!/usr/bin/env bash
# Mutation runs against the knotcast program from outside: a .kc file is
# changed at random (bytes overwritten, cut, bytes inserted, a piece
# repeated) and given to `knotcast decode`, RUNS times:
#
#   scripts/mutate_decode.sh [RUNS] [INPUT.kc]   # default 1000, fuzz/seeds/small.kc
#
# Every run must end within 30 s with exit status 0 (a whole output file) or
# a one-line error and a non-zero status with no output file left; a signal,
# a hang, more than one line of error or a half-written file fails the
# script, and the input is kept as build/mutate_decode/failure-N.kc. Uses
# build/bin/knotcast (scripts/setup.sh builds it); RANDOM_SEED fixes the
# mutations (default 1).
set -euo pipefail

runs="${1:-1000}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
input="${2:-$root/fuzz/seeds/small.kc}"
knotcast="$root/build/bin/knotcast"
[[ "$runs" =~ ^[0-9]+$ ]] || { echo "usage: scripts/mutate_decode.sh [RUNS] [INPUT.kc]" >&2; exit 2; }
[[ -x "$knotcast" ]] || { echo "mutate_decode.sh: error: $knotcast is missing (run scripts/setup.sh)" >&2; exit 2; }
[[ -s "$input" ]] || { echo "mutate_decode.sh: error: cannot read $input" >&2; exit 2; }

keep="$root/build/mutate_decode"
mkdir -p "$keep"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
RANDOM="${RANDOM_SEED:-1}"
size=$(stat -c %s "$input")
rand() { echo $(((RANDOM << 15 | RANDOM) % $1)); }  # 0..$1-1

mutate() {  # $1: the mutated copy
  local out="$1" kind off len n i
  kind=$(rand 4)
  case "$kind" in
    0)  # 1..8 bytes overwritten
      cp "$input" "$out"
      n=$(($(rand 8) + 1))
      for ((i = 0; i < n; i++)); do
        printf "\\x$(printf %02x "$(rand 256)")" | dd of="$out" bs=1 seek="$(rand "$size")" conv=notrunc status=none
      done
      ;;
    1)  # cut
      head -c "$(rand "$size")" "$input" >"$out"
      ;;
    2)  # 1..16 random bytes inserted
      off=$(rand "$size")
      n=$(($(rand 16) + 1))
      { head -c "$off" "$input"; head -c "$n" /dev/urandom; tail -c +"$((off + 1))" "$input"; } >"$out"
      ;;
    3)  # a piece repeated
      off=$(rand "$size")
      len=$(($(rand 256) + 1))
      { head -c "$((off + len))" "$input"; tail -c +"$((off + 1))" "$input"; } >"$out"
      ;;
  esac
}

ok=0 refused=0 failures=0
for ((r = 1; r <= runs; r++)); do
  mutated="$work/in.kc" out="$work/out.y4m"
  rm -f "$out"
  mutate "$mutated"
  status=0
  timeout 30 "$knotcast" decode "$mutated" -o "$out" >/dev/null 2>"$work/err" || status=$?
  lines=$(wc -l <"$work/err")
  problem=""
  if ((status == 124)); then problem="hang"
  elif ((status > 128)); then problem="signal $((status - 128))"
  elif ((status == 0)); then
    [[ -s "$out" ]] || problem="success without an output file"
  else
    ((lines == 1)) || problem="$lines lines of error"
    [[ ! -e "$out" ]] || problem="output left behind after an error"
  fi
  if [[ -n "$problem" ]]; then
    failures=$((failures + 1))
    cp "$mutated" "$keep/failure-$r.kc"
    echo "mutate_decode.sh: run $r: $problem (kept as $keep/failure-$r.kc)" >&2
    head -n 3 "$work/err" >&2
  elif ((status == 0)); then ok=$((ok + 1))
  else refused=$((refused + 1))
  fi
done
echo "mutate_decode.sh: $runs runs on $(basename "$input"): $ok decoded, $refused refused with one line, $failures failures"
((failures == 0))
