#!/usr/bin/env bash
# The real-resolution check (issue 19): SPADE-2's large sequences (4 scenes of seed 1 rendered at
# 1024x1024, the same 4 at 512x512 and at 256x256, the training resolution of the SPADE-2 frame
# model) scored three ways: the model at working resolution (spade-infer's default, --scale auto),
# the model on the full frame (--scale 1), and the identity. Then per scene the PSNR of each
# large render against the same scene at 256 (spade-report resolution -> docs/resolution.md).
#   D=data/spade-2 RUNS=runs2 RES=results-2b/large scripts/resolution_check.sh
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
R="${CARGO_TARGET_DIR:-$REPO/target}/release/spade-report"
D="${D:-data/spade-2}"
RUNS="${RUNS:-runs2}"
RES="${RES:-results-2b/large}"
for data in "$D-large-256" "$D-large-512" "$D-large"; do
  [ -f "$data/manifest.json" ] || { echo "resolution_check: $data missing (make dataset-2 renders it)" >&2; exit 1; }
  for split in train val test heldout; do
    "$R" eval --data "$data" --split "$split" --out "$RES" --methods "identity,frame=$RUNS/frame.onnx,frame-mini=models/frame.onnx" --quiet
    "$R" eval --data "$data" --split "$split" --out "$RES" --methods "frame=$RUNS/frame.onnx,frame-mini=models/frame.onnx" --scale auto --quiet
  done
done
"$R" resolution --results "$RES" "$D-large-256" "$D-large-512" "$D-large" > "$REPO/docs/resolution.md"
echo "resolution_check: docs/resolution.md"
