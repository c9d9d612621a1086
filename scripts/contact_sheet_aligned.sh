#!/usr/bin/env bash
# Contact sheet of one dataset sequence for the aligned model: rows input | frame model | aligned
# (estimated flow, window 5) | ground truth, every 4th frame, as JPEG.
#   RUNS=runs/aligned scripts/contact_sheet_aligned.sh data/spade-2/seq_00013 docs/aligned_contact_print.jpg
# FRAME: the frame model (default: the shipped one, the aligned recipe's first stage). Both run at
# the frames' own size on every tile (--scale 1 --dense), as spade-report eval runs them.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${CARGO_TARGET_DIR:-$REPO/target}/release"
RUNS="${RUNS:-$REPO/runs/aligned}"
FRAME="${FRAME:-$REPO/models/frame.onnx}"
SEQ="$1"; OUT="$2"
T="$(mktemp -d)"; trap 'rm -rf "$T"' EXIT
n="$(ls "$SEQ/specular" | wc -l)"
"$BIN/spade-infer" "$SEQ/specular" -o "$T/frame" --model "$FRAME" --scale 1 --dense -q
"$BIN/spade-infer" "$SEQ/specular" -o "$T/aligned" --method aligned --model "$RUNS/aligned.onnx" \
  --frame-model "$FRAME" --fuse-window 5 --window "$n" --overlap 0 --scale 1 --dense -q
cols=$(( (n + 3) / 4 ))
i=0
for d in "$SEQ/specular" "$T/frame" "$T/aligned" "$SEQ/diffuse"; do
  ffmpeg -v error -nostdin -y -framerate 30 -i "$d/%04d.png" -vf "select='not(mod(n\,4))',tile=${cols}x1" -frames:v 1 "$T/row$i.png"
  i=$((i+1))
done
ffmpeg -v error -nostdin -y -i "$T/row0.png" -i "$T/row1.png" -i "$T/row2.png" -i "$T/row3.png" -filter_complex vstack=inputs=4 -q:v 3 "$OUT"
echo "contact sheet: $OUT (rows: input, frame, aligned, ground truth; every 4th frame)"
