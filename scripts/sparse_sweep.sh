#!/usr/bin/env bash
# Sparse tiles, error against run time (issue 19): the SPADE-2 frame model on SPADE-2 test at its
# own resolution (256: 9 tiles of 128 per frame) and the shipped frame model on SPADE-mini test,
# dense and with sparse tiles at candidate levels 0.5 (the default), 0.7 and 0.9; paired PSNR
# against dense, the share of tiles left out (eval's own count) and ms per frame.
#   D2=data/spade-2 DM=data/spade-mini RUNS=runs2 RES=results-2b scripts/sparse_sweep.sh
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
R="${CARGO_TARGET_DIR:-$REPO/target}/release/spade-report"
D2="${D2:-data/spade-2}"; DM="${DM:-data/spade-mini}"; RUNS="${RUNS:-runs2}"; RES="${RES:-results-2b}"
for t in 0.5 0.7 0.9; do
  "$R" eval --data "$D2" --split test --out "$RES/test" --methods "frame=$RUNS/frame.onnx" --sparse "$t" 2>&1 | grep "tiles run" || true
  "$R" eval --data "$DM" --split test --out "$RES/mini" --methods "frame-mini=models/frame.onnx" --sparse "$t" 2>&1 | grep "tiles run" || true
done
"$R" paired --results "$RES/test" --data "$D2" frame-sparse-0.5:frame frame-sparse-0.7:frame frame-sparse-0.9:frame | grep -E "A - B|sparse-0\.[579] - frame \||^\|---" | awk '!seen[$0]++'
"$R" paired --results "$RES/mini" --data "$DM" frame-mini-sparse-0.5:frame-mini frame-mini-sparse-0.7:frame-mini frame-mini-sparse-0.9:frame-mini | grep -E "sparse-0\.[579] - frame-mini \|" | awk '!seen[$0]++'
