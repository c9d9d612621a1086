#!/usr/bin/env bash
# make train: the ablation recipe, one budget for the three architectures (docs/results.md, tries 1-15).
# Every stage: width WIDTH (48: 619k parameters, 3.6 GMAC per 128x128 frame), convolutions in bfloat16
# (--bf16 where the CPU has AMX: 2.4x faster steps there at equal validation PSNR, try 8; BF16=0 for f32), crop 64, batch 16,
# 300 steps an epoch.
#   stage 1  the frame model from scratch, STAGE1_EPOCHS x STEPS steps (seed 0)  -> RUNS/stage1/frame
#   stage 2  the frame model continued from stage 1's best, STAGE2_EPOCHS x STEPS (seed 3, lr 1e-4)
#            with the 1 - SSIM term (weight 3.0) added to the loss (tries 11, 13)     -> RUNS/stage2/frame
#   stage 3  frame, temporal and temporal-nolstm, each warm-started from stage 2's best (the
#            temporal model's LSTM starts with a zero residual, so all three start as the same
#            network), STAGE3_EPOCHS x STEPS with identical settings (windows of 4, seed 2, lr 1e-4,
#            highlight weight 1.0, the SSIM term), training only what follows the bottleneck
#            (decoder, gates, output; and the LSTM where there is one), in parallel, one libtorch
#            thread each                                                          -> RUNS/stage3/ARCH
# Why this shape: trained whole in the temporal regime (windows of consecutive frames: 4 independent
# crops per batch instead of 16), the temporal family lost validation PSNR from the same start
# (tries 2a, 2b), LSTM or not; sharing the trained front end isolates what the LSTM adds.
# Resumable: a finished stage is skipped, an interrupted one continues (--resume).
# Logs: RUNS/stage1.log, RUNS/stage2.log, RUNS/stage3/ARCH.log.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
DATASET="${DATASET:-data/spade-mini}"
RUNS="${RUNS:-runs}"
STEPS="${STEPS:-300}"
STAGE1_EPOCHS="${STAGE1_EPOCHS:-12}"
STAGE2_EPOCHS="${STAGE2_EPOCHS:-4}"
STAGE3_EPOCHS="${STAGE3_EPOCHS:-3}"
WIDTH="${WIDTH:-48}"
# bf16 where the CPU has AMX (amx_bf16 in /proc/cpuinfo), f32 elsewhere: without AMX libtorch
# falls back to a slow bf16 convolution (on an AMD EPYC 300 frame-model steps did not finish in 10
# minutes, against 2.3 s a step in f32). BF16=0 or BF16=1 chooses.
BF16="${BF16:-$(grep -qw amx_bf16 /proc/cpuinfo && echo 1 || echo 0)}"
PRECISION=()
[ "$BF16" = 1 ] && PRECISION=(--bf16)
BIN="${CARGO_TARGET_DIR:-target}/release/spade-train"
COMMON=(--data "$DATASET" --steps "$STEPS" --crop 64 --batch 16 --threads 1 --width "$WIDTH" "${PRECISION[@]}" -q)

# fit_or_resume DIR EPOCHS ARGS...: start a run, or continue it if it exists and is unfinished.
fit_or_resume() {
  local dir="$1" epochs="$2"; shift 2
  if [ -f "$dir/state.json" ] && grep -Eq "\"epoch\": $epochs,|\"stopped_early\": true" "$dir/state.json"; then
    echo "train: $dir already done" >&2; return 0
  fi
  local resume=()
  [ -f "$dir/config.json" ] && resume=(--resume)
  "$BIN" fit --out "$dir" --epochs "$epochs" "${COMMON[@]}" "$@" "${resume[@]}"
}

mkdir -p "$RUNS/stage3"
fit_or_resume "$RUNS/stage1/frame" "$STAGE1_EPOCHS" --arch frame --window 8 --seed 0 >> "$RUNS/stage1.log" 2>&1
fit_or_resume "$RUNS/stage2/frame" "$STAGE2_EPOCHS" --arch frame --window 8 --seed 3 --lr 1e-4 --ssim-weight 3.0 \
  --init "$RUNS/stage1/frame/best.safetensors" >> "$RUNS/stage2.log" 2>&1
pids=()
for a in frame temporal temporal-nolstm; do
  only="dec,gate,out"
  [ "$a" = temporal ] && only="lstm.,dec,gate,out"
  fit_or_resume "$RUNS/stage3/$a" "$STAGE3_EPOCHS" --arch "$a" --window 4 --seed 2 --highlight-weight 1.0 --lr 1e-4 --ssim-weight 3.0 \
    --train-only "$only" --init "$RUNS/stage2/frame/best.safetensors" >> "$RUNS/stage3/$a.log" 2>&1 &
  pids+=($!)
done
status=0
for p in "${pids[@]}"; do wait "$p" || status=1; done
echo "train: done (status $status); make models exports $RUNS/stage3/*" >&2
exit $status
