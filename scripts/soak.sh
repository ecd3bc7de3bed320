#!/usr/bin/env bash
# Soak: streams a clip looped for MINUTES over 127.0.0.1 with impairment and
# samples the sender's and the receiver's resident memory every 10 s.
#
#   scripts/soak.sh MINUTES [IMPAIRMENT]     # default loss=0.1; needs build/ (scripts/setup.sh)
#
# Prints the samples, the receiver's report, and a verdict: the receiver's
# memory may grow by less than 5 MB after the first minute, and no freeze
# may last longer than 1 s. Exit status 0 only when both hold.
set -Eeuo pipefail

minutes="${1:-}"
impair="${2:-loss=0.1}"
[[ "$minutes" =~ ^[0-9]+$ ]] && ((minutes > 0)) || { echo "usage: scripts/soak.sh MINUTES [IMPAIRMENT]" >&2; exit 2; }
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="$root/${KNOTCAST_BUILD_DIR:-build}/bin/knotcast"
[[ -x "$bin" ]] || { echo "soak.sh: $bin not found: run scripts/setup.sh first" >&2; exit 1; }
clip="/usr/share/doc/opencv-doc/examples/data/Megamind.avi"
work="$(mktemp -d)"
cleanup() {
  kill "${send_pid:-}" "${recv_pid:-}" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT

seconds=$((minutes * 60))
echo "soak.sh: looping $clip for $minutes min at 240x176 ($impair)"
ffmpeg -nostdin -v error -stream_loop -1 -i "$clip" -an -t "$seconds" -vf "scale=240:176:flags=area" \
  -c:v libx264 -preset veryfast -crf 16 -pix_fmt yuv420p "$work/loop.mp4"

port=$(( 20000 + RANDOM % 20000 ))
"$bin" recv --listen "$port" -o "$work/received.mp4" >"$work/recv.out" 2>"$work/recv.err" &
recv_pid=$!
sleep 0.5
"$bin" send "$work/loop.mp4" --to "127.0.0.1:$port" --impair "$impair" >"$work/send.out" 2>"$work/send.err" &
send_pid=$!

rss() { awk '/^VmRSS:/ { print $2 }' "/proc/$1/status" 2>/dev/null || echo 0; }
echo "  time_s  sender_rss_kb  receiver_rss_kb"
samples=()
t=0
while kill -0 "$recv_pid" 2>/dev/null; do
  r=$(rss "$recv_pid")
  s=$(rss "$send_pid")
  printf '  %6d  %13s  %15s\n' "$t" "$s" "$r"
  samples+=("$t $r")
  sleep 10
  t=$((t + 10))
done
wait "$send_pid" || { cat "$work/send.err" >&2; echo "soak.sh: the sender failed" >&2; exit 1; }
wait "$recv_pid" || { cat "$work/recv.err" >&2; echo "soak.sh: the receiver failed" >&2; exit 1; }
cat "$work/send.out" "$work/recv.out"

# Growth of the receiver's memory from the first sample at or after 60 s to the largest later one.
growth_kb=$(printf '%s\n' "${samples[@]}" | awk '$1 >= 60 { if (!base) base = $2; if ($2 > top) top = $2 } END { print (base ? top - base : 0) }')
freeze=$(grep -o 'longest freeze [0-9.]*' "$work/recv.out" | grep -o '[0-9.]*$' || echo 99)
echo "soak.sh: receiver memory grew by ${growth_kb} kB after the first minute; longest freeze ${freeze} s"
if ((growth_kb < 5120)) && awk -v f="$freeze" 'BEGIN { exit !(f <= 1.0) }'; then
  echo "soak.sh: flat and never stalled"
else
  echo "soak.sh: FAILED (growth must stay under 5 MB, no freeze over 1 s)"
  exit 1
fi
