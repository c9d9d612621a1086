#!/usr/bin/env bash
# The frame model for real footage: the shipped SPADE-mini frame model fine-tuned on SPADE-2 with
# SPADE-mini mixed in (so nothing learnt there is lost), exported with its card, then scored against
# the shipped model on SPADE-2 test and heldout and on SPADE-mini test (paired, the same sequences).
#   DATASET2=data/spade-2 DATASET=data/spade-mini RUNS=runs/frame2 RESULTS=results-frame2 scripts/frame2.sh
# Resumable: a finished run is not trained again, an interrupted one continues (--resume); eval caches.
# Recipe (docs/realworld.md): both datasets drawn equally often (--balance), all variables trained,
# EPOCHS x 300 steps, crops of 64, batch 16, lr 1e-4, highlight weight 1, 1 - SSIM weight 3, seed 4,
# SATURATED the weight of the L1 term over clipped input pixels (default 0: off), BOOST the bound of
# the specular gain augmentation (default 1: off), CHROMA the weight of the chromaticity term under
# highlights (default 0: off), GLINTS the probability of synthetic glints in a window (default 0:
# off), TINT the probability of a coloured illuminant's light in a window (--light-tint; default 0:
# off), SURROUND=1 the surround-colour cue for the gates (--surround; default off), WORKING_SIDE
# the exported working side (default 128), LR the learning rate (default 1e-4), HIGHLIGHT the
# weight of the highlight-attention L1 term (default 1), HIGHLIGHT_REGION where it looks (map: the
# network's own highlight map, the default; union: the map or the pair's mask), MASK_WEIGHT the
# weight of the highlight map's BCE against the pair's mask (default 0.2), MASK_POS the weight of
# the mask's pixels inside that BCE (--mask-pos-weight; default 1), CORRECTION the weight of the L1
# of the full-strength correction x + delta over the pair's mask (--correction-weight; default 0), CROP and BATCH the
# training crops' side and number (default 64 and 16), CONTEXT=1 the dilated context block at the
# bottleneck (--context; default off), HFE_CONTEXT=1 the highlight map's context block (--hfe-context;
# default off), TRAIN_ONLY the
# prefixes of the only variables trained (--train-only, comma-separated; default all), INIT the start,
# one libtorch thread; bf16 convolutions only where the CPU has AMX (BF16=0|1 to choose: without
# AMX libtorch falls back to a slow bf16 convolution; on an AMD EPYC 300 steps did not finish in
# 10 minutes).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
D2="${DATASET2:-data/spade-2}"
DM="${DATASET:-data/spade-mini}"
RUNS="${RUNS:-runs/frame2}"
RES="${RESULTS:-results-frame2}"
EPOCHS="${EPOCHS:-5}"
INIT="${INIT:-models/frame.onnx}"
SATURATED="${SATURATED:-0}"
BOOST="${BOOST:-1}"
CHROMA="${CHROMA:-0}"
GLINTS="${GLINTS:-0}"
ARCH=(); [ "${SURROUND:-0}" = 1 ] && ARCH+=(--surround)
[ "${CONTEXT:-0}" = 1 ] && ARCH+=(--context)
[ "${HFE_CONTEXT:-0}" = 1 ] && ARCH+=(--hfe-context)
ONLY=(); [ -n "${TRAIN_ONLY:-}" ] && ONLY=(--train-only "$TRAIN_ONLY")
T="${CARGO_TARGET_DIR:-target}/release"
BF16="${BF16:-$(grep -qw amx_bf16 /proc/cpuinfo && echo 1 || echo 0)}"
PRECISION=(); [ "$BF16" = 1 ] && PRECISION=(--bf16)
log() { echo "frame2: $* ($(date -u +%TZ))" >&2; }
mkdir -p "$(dirname "$RUNS")"

if [ -f "$RUNS/state.json" ] && grep -Eq "\"epoch\": $EPOCHS,|\"stopped_early\": true" "$RUNS/state.json"; then
  log "$RUNS already trained"
else
  resume=()
  [ -f "$RUNS/config.json" ] && resume=(--resume)
  log "training $RUNS from $INIT on $D2 + $DM"
  "$T/spade-train" fit --arch frame --data "$D2" --mix "$DM" --out "$RUNS" --init "$INIT" --epochs "$EPOCHS" \
    --steps 300 --crop "${CROP:-64}" --batch "${BATCH:-16}" --threads 1 --width 48 "${PRECISION[@]}" --lr "${LR:-1e-4}" "${ONLY[@]}" --highlight-weight "${HIGHLIGHT:-1.0}" \
    --highlight-region "${HIGHLIGHT_REGION:-map}" --mask-weight "${MASK_WEIGHT:-0.2}" --mask-pos-weight "${MASK_POS:-1}" --correction-weight "${CORRECTION:-0}" \
    --ssim-weight 3.0 --saturated-weight "$SATURATED" --specular-boost "$BOOST" --chroma-weight "$CHROMA" --glints "$GLINTS" --light-tint "${TINT:-0}" "${ARCH[@]}" --seed 4 --balance -q "${resume[@]}" >> "$RUNS.log" 2>&1
fi
# The working side spade-infer aims at on real footage (the shipped models' 128; the data's own,
# 256 for SPADE-2, would make real clips 4x slower: docs/realworld.md).
[ -f "$RUNS.onnx" ] || "$T/spade-train" export "$RUNS" --out "$RUNS.onnx" --working-side "${WORKING_SIDE:-128}"
"$T/spade-train" card "$RUNS" > "$RUNS.md"

for split in test heldout; do
  log "eval $D2 $split"
  "$T/spade-report" eval --data "$D2" --split "$split" --out "$RES/spade-2-$split" \
    --methods "identity,frame,frame-2=$RUNS.onnx" --quiet
done
log "eval $DM test"
"$T/spade-report" eval --data "$DM" --split test --out "$RES/mini-test" --methods "identity,frame,frame-2=$RUNS.onnx" --quiet
for r in spade-2-test spade-2-heldout mini-test; do
  echo "## $r: frame-2 against the shipped frame model"
  echo
  "$T/spade-report" paired --results "$RES/$r" frame:frame-2
  echo
done
