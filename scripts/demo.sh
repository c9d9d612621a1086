#!/usr/bin/env bash
# The demo behind `make demo`: the temporal default on the bundled held-out clip, a side-by-side
# video (input | frame | temporal | ground truth) and PSNR against the ground truth.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${CARGO_TARGET_DIR:-$REPO/target}/release"
OUT="$REPO/out/demo"
mkdir -p "$OUT"
CLIP="$REPO/assets/demo/input.mp4"
GT="$REPO/assets/demo/ground_truth.mp4"

psnr() { printf '%.2f dB' "$("$BIN/spade-report" score --pred "$1" --target "$GT" | sed -n 's/^sequence: .* PSNR \([^ ]*\) dB.*/\1/p')"; }

echo "demo: spade-infer $CLIP --temporal"
if "$BIN/spade-infer" "$CLIP" --temporal -o "$OUT/temporal.mp4" --force; then
  "$BIN/spade-infer" "$CLIP" --method frame -o "$OUT/frame.mp4" --force -q
  ffmpeg -v error -nostdin -y -i "$CLIP" -i "$OUT/frame.mp4" -i "$OUT/temporal.mp4" -i "$GT" \
    -filter_complex "hstack=inputs=4" -c:v libx264 -crf 18 -pix_fmt yuv420p "$OUT/side_by_side.mp4"
  echo "demo: PSNR against the ground truth: input $(psnr "$CLIP"), frame $(psnr "$OUT/frame.mp4"), temporal $(psnr "$OUT/temporal.mp4")"
  echo "demo: wrote $OUT/temporal.mp4 and $OUT/side_by_side.mp4 (input | frame | temporal | ground truth)"
  # Glare over print (SPADE-2 held-out): where the neighbours see what the glare hides.
  P="$REPO/assets/demo/print_input.mp4"; PGT="$REPO/assets/demo/print_ground_truth.mp4"
  "$BIN/spade-infer" "$P" --temporal -o "$OUT/print_temporal.mp4" --force -q
  "$BIN/spade-infer" "$P" --method frame -o "$OUT/print_frame.mp4" --force -q
  ffmpeg -v error -nostdin -y -i "$P" -i "$OUT/print_frame.mp4" -i "$OUT/print_temporal.mp4" -i "$PGT" \
    -filter_complex "hstack=inputs=4" -c:v libx264 -crf 18 -pix_fmt yuv420p "$OUT/print_side_by_side.mp4"
  GT="$PGT"
  echo "demo: glare over print: input $(psnr "$P"), frame $(psnr "$OUT/print_frame.mp4"), temporal $(psnr "$OUT/print_temporal.mp4")"
  echo "demo: wrote $OUT/print_side_by_side.mp4 (input | frame | temporal | ground truth)"
else
  echo "demo: this build has no trained temporal model embedded (models/aligned.onnx is missing)."
  echo "demo: running the classical Yang et al. 2010 baseline through the same path instead:"
  "$BIN/spade-infer" "$CLIP" --method yang2010 -o "$OUT/yang2010.mp4" --force
  echo "demo: PSNR against the ground truth: input $(psnr "$CLIP"), yang2010 $(psnr "$OUT/yang2010.mp4")"
fi
