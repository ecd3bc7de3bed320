#!/usr/bin/env bash
# The saving against x264 over several rates: bench/saving_vs_x264.sh on the
# four 240x176 face clips of bench/make_dev_clips.sh, full frame and face,
# at each rate; prints each clip's ratios, then the geometric mean of the
# eight ratios at each rate and of all of them. One run at one rate spreads
# by +-0.02-0.05 (the encoder's choices move with every byte), so choices
# between encoder settings are made over several rates.
#
#   bench/saving_over_rates.sh DIR [KBPS...]      (default 6.5 7 7.5 8 8.5 9 9.5)
#
# DIR holds the clips; their x264 ladders are kept in DIR/ladders (made on
# the first run, which takes a few minutes a clip). KNOTCAST and
# KNOTCAST_ARGS pass through to saving_vs_x264.sh.
set -euo pipefail
dir=${1:?usage: saving_over_rates.sh DIR [KBPS...]}
shift
rates=("$@")
[ ${#rates[@]} -gt 0 ] || rates=(6.5 7 7.5 8 8.5 9 9.5)
here=$(cd "$(dirname "$0")" && pwd)
clips=(megamind240 megacrop240 womanpp240 manpp240)
declare -A roi=([megamind240]=60,40,80,80 [megacrop240]=40,20,120,120 [womanpp240]=62,40,60,72 [manpp240]=70,10,120,110)
for c in "${clips[@]}"; do
  [ -s "$dir/$c.y4m" ] || { echo "saving_over_rates.sh: $dir/$c.y4m is missing (bench/make_dev_clips.sh $dir makes it)" >&2; exit 1; }
done
mkdir -p "$dir/ladders"
results=$(mktemp)
trap 'rm -f "$results"' EXIT
for k in "${rates[@]}"; do
  for c in "${clips[@]}"; do
    X264_LADDER="$dir/ladders/$c.txt" "$here/saving_vs_x264.sh" "$dir/$c.y4m" "$k" "${roi[$c]}" |
      awk -v c="$c" -v k="$k" '/^(full|face) /{ for (i = 1; i <= NF; i++) if ($i == "ratio") r = $(i + 1);
                                                 printf "%s %s %s %s\n", k, c, $1, r }' | tee -a "$results"
  done
done
# A ratio beyond the ladder ("<= x" or "> x") counts at its bound.
mean() {  # mean [KBPS]: the geometric mean of the ratios at one rate, or of all
  awk -v k="${1:-}" '{ r = $4; gsub(/[<=>]/, "", r); if ((k == "" || $1 == k) && r + 0 > 0) { s += log(r); n++ } }
    END { if (n) printf "%s: geometric mean %.3f over %d ratios\n", k == "" ? "all" : "kbit/s " k, exp(s / n), n }' "$results"
}
for k in "${rates[@]}"; do mean "$k"; done
[ ${#rates[@]} -gt 1 ] && mean
exit 0
