#!/usr/bin/env bash
# make train: the ablation's two-stage recipe, one budget for all three architectures.
#   stage 1  the frame model from scratch (STAGE1_EPOCHS x STEPS steps)       -> RUNS/stage1/frame
#   stage 2  frame, temporal and temporal-nolstm, each warm-started from stage 1's best checkpoint
#            (the temporal model's LSTM starts with a zero residual, so all three start from the
#            same network) and trained STAGE2_EPOCHS x STEPS more steps with identical settings,
#            in parallel, one libtorch thread each                                -> RUNS/stage2/ARCH
# Resumable: a finished stage is skipped, an interrupted one continues (--resume).
# Logs: RUNS/stage1.log, RUNS/stage2/ARCH.log.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
DATASET="${DATASET:-data/spade-mini}"
RUNS="${RUNS:-runs}"
STEPS="${STEPS:-300}"
STAGE1_EPOCHS="${STAGE1_EPOCHS:-6}"
STAGE2_EPOCHS="${STAGE2_EPOCHS:-16}"
BIN="${CARGO_TARGET_DIR:-target}/release/spade-train"
COMMON=(--data "$DATASET" --steps "$STEPS" --crop 64 --batch 16 --threads 1 -q)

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

mkdir -p "$RUNS/stage2"
fit_or_resume "$RUNS/stage1/frame" "$STAGE1_EPOCHS" --arch frame --window 8 --seed 0 > "$RUNS/stage1.log" 2>&1
pids=()
for a in frame temporal temporal-nolstm; do
  fit_or_resume "$RUNS/stage2/$a" "$STAGE2_EPOCHS" --arch "$a" --window 4 --seed 1 --highlight-weight 1.0 \
    --init "$RUNS/stage1/frame/best.safetensors" > "$RUNS/stage2/$a.log" 2>&1 &
  pids+=($!)
done
status=0
for p in "${pids[@]}"; do wait "$p" || status=1; done
echo "train: done (status $status); make models exports $RUNS/stage2/*" >&2
exit $status
