#!/usr/bin/env bash
# The saving at equal quality (DESIGN.md, "How figures are counted"): the
# bitrate x264 (-preset veryslow -tune ssim, constant quality, one keyframe,
# raw Annex B stream) needs to reach knotcast's SSIM, divided by knotcast's
# bitrate. Full frame and, with ROI=x,y,w,h, the face region.
#
#   bench/saving_vs_x264.sh SOURCE.y4m KBPS [x,y,w,h]
#
# KNOTCAST_ARGS adds encoder options; X264_LADDER=FILE caches the x264 ladder.
#
# Prints one line per region: knotcast kbit/s and SSIM, the x264 kbit/s at the
# same SSIM (log-rate interpolated between the CRF points that bracket it) and
# the ratio; then the SSIM of the first frame held still. Needs
# build/bin/knotcast (or $KNOTCAST) and ffmpeg.
set -euo pipefail
src=${1:?usage: saving_vs_x264.sh SOURCE.y4m KBPS [x,y,w,h]}
kbps=${2:?usage: saving_vs_x264.sh SOURCE.y4m KBPS [x,y,w,h]}
roi=${3:-}
here=$(cd "$(dirname "$0")/.." && pwd)
knotcast=${KNOTCAST:-$here/build/bin/knotcast}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

frames=$(ffprobe -v error -count_frames -select_streams v:0 -show_entries stream=nb_read_frames -of csv=p=0 "$src")
rate=$(ffprobe -v error -select_streams v:0 -show_entries stream=r_frame_rate -of csv=p=0 "$src")
duration=$(awk -v f="$frames" -v r="$rate" 'BEGIN{split(r,a,"/"); print f*a[2]/a[1]}')

ssim() {  # ssim DISTORTED [crop]
  local prep="setpts=N/(FRAME_RATE*TB),format=yuv420p"  # pair frames by index
  [ -n "${2:-}" ] && prep="crop=$(echo "$2" | awk -F, '{print $3":"$4":"$1":"$2}'),$prep"
  ffmpeg -nostdin -hide_banner -nostats -i "$1" -i "$src" -lavfi "[0:v]$prep[a];[1:v]$prep[b];[a][b]ssim" -f null - 2>&1 |
    sed -n 's/.*All:\([0-9.]*\).*/\1/p' | tail -1
}

"$knotcast" encode "$src" -o "$work/k.kc" --kbps "$kbps" ${KNOTCAST_ARGS:-} --stats "$work/k.json" >/dev/null
"$knotcast" decode "$work/k.kc" -o "$work/k.y4m" >/dev/null
k_kbps=$(awk -v b="$(stat -c %s "$work/k.kc")" -v d="$duration" 'BEGIN{print b*8/d/1000}')

# X264_LADDER=FILE keeps the x264 ladder of this source and ROI for the next run.
if [ -n "${X264_LADDER:-}" ] && [ -s "$X264_LADDER" ]; then
  cp "$X264_LADDER" "$work/x264.txt"
else
: > "$work/x264.txt"
for crf in 51 49 47 45 43 41 39 37 35 33 31 29 27; do
  ffmpeg -nostdin -v error -y -i "$src" -c:v libx264 -preset veryslow -tune ssim -crf "$crf" -g 100000 -keyint_min 100000 \
    -sc_threshold 0 -threads 1 -f h264 "$work/x.264"
  ffmpeg -nostdin -v error -y -i "$work/x.264" -pix_fmt yuv420p "$work/x.y4m"
  x_kbps=$(awk -v b="$(stat -c %s "$work/x.264")" -v d="$duration" 'BEGIN{print b*8/d/1000}')
  echo "$crf $x_kbps $(ssim "$work/x.y4m") $( [ -n "$roi" ] && ssim "$work/x.y4m" "$roi" || echo 0)" >> "$work/x264.txt"
done
[ -n "${X264_LADDER:-}" ] && cp "$work/x264.txt" "$X264_LADDER"
fi

report() {  # report NAME KNOTCAST_SSIM COLUMN
  awk -v name="$1" -v ks="$2" -v kb="$k_kbps" -v col="$3" '
    { r[NR]=$2; s[NR]=$col; n=NR }
    END {
      x=-1
      for (i=1;i<n;i++) if ((s[i]-ks)*(s[i+1]-ks) <= 0 && s[i]!=s[i+1]) {
        t=(ks-s[i])/(s[i+1]-s[i]); x=exp(log(r[i])+t*(log(r[i+1])-log(r[i]))); break }
      if (x<0 && ks<=s[1]) { printf "%-6s knotcast %.2f kbit/s SSIM %.4f | x264 never that low: its floor is %.2f kbit/s at SSIM %.4f | ratio <= %.2f\n", name, kb, ks, r[1], s[1], r[1]/kb; exit }
      if (x<0) { printf "%-6s knotcast %.2f kbit/s SSIM %.4f | beyond the x264 ladder (top %.2f kbit/s at %.4f) | ratio > %.2f\n", name, kb, ks, r[n], s[n], r[n]/kb; exit }
      printf "%-6s knotcast %.2f kbit/s SSIM %.4f | x264 needs %.2f kbit/s | ratio %.2f\n", name, kb, ks, x, x/kb }' "$work/x264.txt"
}
echo "x264 ladder (crf kbit/s ssim_full ssim_roi):"; sed 's/^/  /' "$work/x264.txt"
report full "$(ssim "$work/k.y4m")" 3
[ -n "$roi" ] && report face "$(ssim "$work/k.y4m" "$roi")" 4
# The baseline to beat: the first frame held still.
ffmpeg -nostdin -v error -y -i "$src" -vf "trim=end_frame=1,loop=loop=$((frames - 1)):size=1" -pix_fmt yuv420p "$work/frozen.y4m"
echo "frozen first frame: SSIM full $(ssim "$work/frozen.y4m")$( [ -n "$roi" ] && echo " face $(ssim "$work/frozen.y4m" "$roi")")"
exit 0
