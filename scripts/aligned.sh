#!/usr/bin/env bash
# make aligned: the aligned temporal model's recipe and its ablation (issue 18; docs/aligned.md).
#   1. the frame model fine-tuned on SPADE-2 from the shipped SPADE-mini frame model
#      (models/frame.onnx), FRAME_EPOCHS x 300 steps                     -> RUNS/frame, RUNS/frame.onnx
#   2. its estimates and highlight maps of every frame of SPADE-2 and SPADE-mini
#      (scripts/aligned_cache.sh)                                         -> DATA/cache/frame2
#   3. today's unaligned temporal model from 1 (LSTM, decoder, gates, output; windows of 4)
#                                                                          -> RUNS/temporal(.onnx)
#   4. the fusion stage, FUSE_EPOCHS x 300 steps each, SPADE-2 with SPADE-mini mixed in:
#      aligned (estimated flow, LSTM), aligned-exact (exact flow, LSTM: the oracle),
#      aligned-nolstm (estimated flow, no LSTM)                           -> RUNS/aligned-*(.onnx)
# Measured (docs/aligned.md): stage 1 without SPADE-mini mixed in lost 2.3 dB on SPADE-mini's test
# split against the shipped frame model; the next run should give it --mix "$DM" as stages 3-4 have.
# Needs data/spade-2 (make dataset-2) and data/spade-mini (make dataset). Resumable: finished
# runs are skipped, unfinished ones continue (--resume); flows are cached per sequence.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
D2="${DATASET2:-data/spade-2}"
DM="${DATASET:-data/spade-mini}"
RUNS="${RUNS:-runs/aligned}"
FRAME_EPOCHS="${FRAME_EPOCHS:-5}"
FUSE_EPOCHS="${FUSE_EPOCHS:-6}"
T="${CARGO_TARGET_DIR:-target}/release"
mkdir -p "$RUNS"
done_run() { [ -f "$1/state.json" ] && grep -Eq "\"epoch\": $2,|\"stopped_early\": true" "$1/state.json"; }
resume() { [ -f "$1/config.json" ] && echo --resume || true; }

if ! done_run "$RUNS/frame" "$FRAME_EPOCHS"; then
  "$T/spade-train" fit --arch frame --data "$D2" --out "$RUNS/frame" --epochs "$FRAME_EPOCHS" --steps 300 --crop 64 \
    --batch 16 --threads 1 --width 48 --bf16 --window 8 --seed 4 --lr 1e-4 --ssim-weight 3.0 --highlight-weight 1.0 \
    --init models/frame.onnx $(resume "$RUNS/frame") >> "$RUNS/frame.log" 2>&1
fi
[ -f "$RUNS/frame.onnx" ] || "$T/spade-train" export "$RUNS/frame" --out "$RUNS/frame.onnx"
for d in "$D2" "$DM"; do scripts/aligned_cache.sh "$d" "$RUNS/frame.onnx" frame2; done

if ! done_run "$RUNS/temporal" 3; then
  "$T/spade-train" fit --arch temporal --data "$D2" --mix "$DM" --out "$RUNS/temporal" --epochs 3 --steps 300 --crop 64 \
    --batch 16 --threads 1 --width 48 --bf16 --window 4 --seed 2 --lr 1e-4 --ssim-weight 3.0 --highlight-weight 1.0 \
    --train-only "lstm.,dec,gate,out" --init "$RUNS/frame/best.safetensors" $(resume "$RUNS/temporal") >> "$RUNS/temporal.log" 2>&1
fi
[ -f "$RUNS/temporal.onnx" ] || "$T/spade-train" export "$RUNS/temporal" --out "$RUNS/temporal.onnx"

fuse() {
  local name="$1"; shift
  if ! done_run "$RUNS/$name" "$FUSE_EPOCHS"; then
    "$T/spade-train" fuse --data "$D2" --mix "$DM" --cache frame2 --out "$RUNS/$name" --epochs "$FUSE_EPOCHS" --steps 300 \
      --seed 1 "$@" $(resume "$RUNS/$name") >> "$RUNS/$name.log" 2>&1
  fi
  [ -f "$RUNS/$name.onnx" ] || "$T/spade-train" export-fusion "$RUNS/$name" --out "$RUNS/$name.onnx"
}
fuse aligned --flow estimated
fuse aligned-exact --flow exact
fuse aligned-nolstm --flow estimated --no-lstm
echo "aligned: done; evaluate with scripts/aligned_eval.sh" >&2
