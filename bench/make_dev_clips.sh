#!/usr/bin/env bash
# Makes the development clips the README's figures come from, out of
# OpenCV's sample videos (Debian package opencv-doc), as lossless y4m:
#
#   bench/make_dev_clips.sh DIR
#
#   megamind240.y4m   Megamind.avi scaled to 240x176 (1/3): 11.3 s, 8 shots
#   megacrop240.y4m   its centre 360x264 crop scaled to 240x176: closer faces, 11.3 s
#   womanpp240.y4m    one shot (frames 3-97, a woman talking), played forward,
#                     backward, forward, backward: 15.8 s without a cut
#   manpp240.y4m      the same for the close-up of a man (frames 202-270): 11.5 s
#   vtest240.y4m      vtest.avi (a static camera, people walking), first 30 s, 240x176
#   *_30.y4m          the four face clips at 30 fps (FFmpeg's minterpolate, blend mode),
#                     for the knot bits a frame at 30 fps
#   megamind720_30.y4m  Megamind.avi itself made 30 fps the same way (720x528)
#   megamind360_30.y4m  that, scaled to 360x264
#   crop320_30.y4m    its centre 480x352 scaled to 320x240 (closer faces)
#   megamind480_30.y4m       megamind720_30 scaled to 480x352
#   megamindright360_30.y4m  its right 360x264 (x 300) at full size
#   womanzoom240_30.y4m      womanpp240_30's centre 160x120 scaled to 240x176
#                     (these three check the params suite's compact point
#                     on clips it was not chosen on)
#
# Face regions used with them (x,y,w,h): megamind240 60,40,80,80;
# megacrop240 40,20,120,120; womanpp240 62,40,60,72; manpp240 70,10,120,110;
# megamind720_30 414,18,164,164; megamind360_30 207,9,82,82; crop320_30
# 65,81,88,88; megamind480_30 276,12,109,109; megamindright360_30
# 114,18,164,164; womanzoom240_30 33,30,90,108 (the faces the tracker finds
# in their first shots).
set -euo pipefail
out=${1:?usage: make_dev_clips.sh DIR}
data=/usr/share/doc/opencv-doc/examples/data
mkdir -p "$out"
ff() { ffmpeg -nostdin -v error -y "$@"; }
pingpong="[0:v]split[a][b];[b]reverse[r];[a][r]concat=n=2:v=1[f];[f]split[f1][f2];[f1][f2]concat=n=2:v=1"
ff -i "$data/Megamind.avi" -vf scale=240:176:flags=area -pix_fmt yuv420p "$out/megamind240.y4m"
ff -i "$data/Megamind.avi" -vf "crop=360:264:180:80,scale=240:176:flags=area" -pix_fmt yuv420p "$out/megacrop240.y4m"
ff -i "$out/megamind240.y4m" -vf "select='between(n,3,97)'" -vsync 0 -pix_fmt yuv420p "$out/.shot.y4m"
ff -i "$out/.shot.y4m" -filter_complex "$pingpong" -pix_fmt yuv420p "$out/womanpp240.y4m"
ff -i "$out/megamind240.y4m" -vf "select='between(n,202,270)'" -vsync 0 -pix_fmt yuv420p "$out/.shot.y4m"
ff -i "$out/.shot.y4m" -filter_complex "$pingpong" -pix_fmt yuv420p "$out/manpp240.y4m"
rm -f "$out/.shot.y4m"
ff -i "$data/vtest.avi" -t 30 -vf "scale=240:180:flags=area,crop=240:176" -pix_fmt yuv420p "$out/vtest240.y4m"
for clip in megamind240 megacrop240 womanpp240 manpp240; do
  ff -i "$out/$clip.y4m" -vf "minterpolate=fps=30:mi_mode=blend" -pix_fmt yuv420p "$out/${clip}_30.y4m"
done
ff -i "$data/Megamind.avi" -vf "minterpolate=fps=30:mi_mode=blend" -pix_fmt yuv420p "$out/megamind720_30.y4m"
ff -i "$out/megamind720_30.y4m" -vf scale=360:264:flags=area -pix_fmt yuv420p "$out/megamind360_30.y4m"
ff -i "$out/megamind720_30.y4m" -vf "crop=480:352:120:60,scale=320:240:flags=area" -pix_fmt yuv420p "$out/crop320_30.y4m"
ff -i "$out/megamind720_30.y4m" -vf scale=480:352:flags=area -pix_fmt yuv420p "$out/megamind480_30.y4m"
ff -i "$out/megamind720_30.y4m" -vf "crop=360:264:300:0" -pix_fmt yuv420p "$out/megamindright360_30.y4m"
ff -i "$out/womanpp240_30.y4m" -vf "crop=160:120:40:20,scale=240:176:flags=area" -pix_fmt yuv420p "$out/womanzoom240_30.y4m"
ls -l "$out"
