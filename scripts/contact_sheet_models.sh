#!/usr/bin/env bash
# A contact sheet comparing frame models on the real clips (scripts/realworld.sh builds them):
# frame N of each clip at SIZE, cropped where the highlights are; columns: the input, then each
# model at working resolution (spade-infer's default), or at a given --scale after `@`.
#   MODELS="old=models/frame-mini.onnx new=runs/frame2.onnx new128=runs/frame2.onnx@0.1185" \
#     SIZE=1080 scripts/contact_sheet_models.sh docs/realworld_contact_models.jpg
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
B="${CARGO_TARGET_DIR:-$REPO/target}/release/spade-infer"
IN="${IN:-$REPO/data/realworld}"
OUT="${1:?usage: MODELS=\"label=model.onnx[@scale] ...\" $0 OUT.jpg}"
SIZE="${SIZE:-1080}"
N="${N:-15}"
read -r -a MODELS <<< "${MODELS:?MODELS is empty}"
W="$(mktemp -d)"
trap 'rm -rf "$W"' EXIT
# Crops at 1080p (x scaled for the other sizes): cup's lid, the box's lid, the espresso cup's handle.
declare -A CROP=([cup]="480:360:600:240" [box]="800:500:340:80" [coffee]="800:500:500:560")
scale_crop() { awk -v s="$1" -v c="$2" 'BEGIN { split(c, a, ":"); printf "%d:%d:%d:%d", a[1]*s, a[2]*s, a[3]*s, a[4]*s }'; }
rows=()
for c in cup box coffee; do
  clip="$IN/${c}_${SIZE}.mp4"
  [ "$c" = coffee ] && [ "$SIZE" = 480 ] && clip="$IN/coffee_320.mp4"
  [ -f "$clip" ] || { echo "contact_sheet_models: $clip: no such clip (run scripts/realworld.sh)" >&2; exit 2; }
  h=$(ffprobe -v error -select_streams v:0 -show_entries stream=height -of csv=p=0 "$clip")
  crop=$(scale_crop "$(awk -v h="$h" 'BEGIN { print h / 1080 }')" "${CROP[$c]}")
  ffmpeg -v error -y -i "$clip" -vf "select=eq(n\,$N)" -frames:v 1 "$W/$c.png"
  inputs=(-i "$W/$c.png")
  for spec in "${MODELS[@]}"; do
    label="${spec%%=*}"; rest="${spec#*=}"; model="${rest%@*}"; sc=()
    [[ "$rest" == *@* ]] && sc=(--scale "${rest##*@}")
    "$B" "$W/$c.png" -o "$W/${c}_$label.png" --model "$model" "${sc[@]}" -q
    inputs+=(-i "$W/${c}_$label.png")
  done
  n=$(( ${#MODELS[@]} + 1 )); f=""; s=""
  for ((i = 0; i < n; i++)); do f+="[$i]crop=$crop,scale=400:-2[v$i];"; s+="[v$i]"; done
  ffmpeg -v error -y "${inputs[@]}" -filter_complex "${f}${s}hstack=$n" "$W/row_$c.png"
  rows+=(-i "$W/row_$c.png")
done
ffmpeg -v error -y "${rows[@]}" -filter_complex "[0][1][2]vstack=3" "$W/sheet.png"
ffmpeg -v error -y -i "$W/sheet.png" -q:v 3 "$OUT"
cp "$W/sheet.png" "${SHEET_PNG:-/tmp/contact_models.png}"
echo "contact sheet: $OUT (columns: input ${MODELS[*]})"
