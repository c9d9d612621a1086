#!/usr/bin/env bash
# docs/realworld_contact.jpg: real clips at 1080p (scripts/realworld.sh builds them), frame 15,
# cropped where the highlights are. Columns: input | frame model at working resolution (the
# default) | temporal model at working resolution | frame model on the full frame (--scale 1).
# Rows: cup (OpenCV's cup.mp4), box (box.mp4), coffee (scikit-image's photograph, panned), mugs
# (KDE's Colorful Cups photograph, panned over its own pixels).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
B="${CARGO_TARGET_DIR:-$REPO/target}/release/spade-infer"
IN="${IN:-$REPO/data/realworld}"
W="$(mktemp -d)"
trap 'rm -rf "$W"' EXIT
N=15
declare -A CROP=([cup]="480:360:600:240" [box]="800:500:340:80" [coffee]="800:500:500:560" [mugs]="800:500:1000:300")
rows=()
for c in cup box coffee mugs; do
  clip="$IN/${c}_1080.mp4"
  ffmpeg -v error -y -i "$clip" -vf "select=eq(n\,$N)" -frames:v 1 "$W/$c.png"
  "$B" "$clip" -o "$W/${c}_frame.mp4" -q
  "$B" "$clip" -o "$W/${c}_temporal.mp4" --temporal -q
  "$B" "$W/$c.png" -o "$W/${c}_full.png" --scale 1 -q
  for v in frame temporal; do ffmpeg -v error -y -i "$W/${c}_$v.mp4" -vf "select=eq(n\,$N)" -frames:v 1 "$W/${c}_$v.png"; done
  ffmpeg -v error -y -i "$W/$c.png" -i "$W/${c}_frame.png" -i "$W/${c}_temporal.png" -i "$W/${c}_full.png" -filter_complex \
    "[0]crop=${CROP[$c]},scale=400:-2[a];[1]crop=${CROP[$c]},scale=400:-2[b];[2]crop=${CROP[$c]},scale=400:-2[c];[3]crop=${CROP[$c]},scale=400:-2[d];[a][b][c][d]hstack=4" \
    "$W/row_$c.png"
  rows+=(-i "$W/row_$c.png")
done
ffmpeg -v error -y "${rows[@]}" -filter_complex "[0][1][2][3]vstack=4" "$W/sheet.png"
ffmpeg -v error -y -i "$W/sheet.png" -q:v 3 "$REPO/docs/realworld_contact.jpg"
cp "$W/sheet.png" "${SHEET_PNG:-/tmp/realworld_contact.png}"
echo "contact sheet: docs/realworld_contact.jpg"
