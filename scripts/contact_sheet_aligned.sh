#!/usr/bin/env bash
# Contact sheet of one dataset sequence for the aligned model: rows input | frame model | aligned
# (estimated flow, window 5) | ground truth, every 4th frame, as JPEG.
#   RUNS=runs/aligned scripts/contact_sheet_aligned.sh data/spade-2/seq_00013 docs/aligned_contact_print.jpg
# FUSIONS="A.onnx B.onnx": one aligned row per fusion file, in that order (default: RUNS/aligned.onnx).
# FRAME: the frame model (default: the shipped one, the aligned recipe's first stage). Both run at
# the frames' own size on every tile (--scale 1 --dense), as spade-report eval runs them.
# FUSE_WINDOW: the fusion stage's window (default 5; 9 for one trained at radius 4).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${CARGO_TARGET_DIR:-$REPO/target}/release"
RUNS="${RUNS:-$REPO/runs/aligned}"
FRAME="${FRAME:-$REPO/models/frame.onnx}"
SEQ="$1"; OUT="$2"
T="$(mktemp -d)"; trap 'rm -rf "$T"' EXIT
n="$(ls "$SEQ/specular" | wc -l)"
"$BIN/spade-infer" "$SEQ/specular" -o "$T/frame" --model "$FRAME" --scale 1 --dense -q
rows=("$SEQ/specular" "$T/frame")
k=0
for f in ${FUSIONS:-$RUNS/aligned.onnx}; do
  "$BIN/spade-infer" "$SEQ/specular" -o "$T/aligned$k" --method aligned --model "$f" \
    --frame-model "$FRAME" --fuse-window "${FUSE_WINDOW:-5}" --window "$n" --overlap 0 --scale 1 --dense -q
  rows+=("$T/aligned$k")
  k=$((k+1))
done
rows+=("$SEQ/diffuse")
cols=$(( (n + 3) / 4 ))
ins=()
for i in "${!rows[@]}"; do
  ffmpeg -v error -nostdin -y -framerate 30 -i "${rows[$i]}/%04d.png" -vf "select='not(mod(n\,4))',tile=${cols}x1" -frames:v 1 "$T/row$i.png"
  ins+=(-i "$T/row$i.png")
done
ffmpeg -v error -nostdin -y "${ins[@]}" -filter_complex vstack=inputs=${#rows[@]} -q:v 3 "$OUT"
echo "contact sheet: $OUT (rows: input, frame, ${FUSIONS:-$RUNS/aligned.onnx}, ground truth; every 4th frame)"
