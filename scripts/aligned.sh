#!/usr/bin/env bash
# make aligned: the aligned temporal model's recipe and its ablation (issue 18; docs/aligned.md).
#   1. the frame stage is the shipped frame model (models/frame.onnx): the model the aligned one
#      must beat, unchanged (a first try fine-tuned it on SPADE-2 alone and lost 2.3 dB on SPADE-mini)
#   2. its estimates and highlight maps of every frame of SPADE-2 (and SPADE-mini when present)
#      (scripts/aligned_cache.sh)                                         -> DATA/cache/frame-mini
#   3. the fusion stage, FUSE_EPOCHS x 300 steps each, on SPADE-2 (SPADE-mini mixed in when
#      present): ARMS of aligned (the motion model's flow: Lucas-Kanade between neighbouring
#      frames' estimates, filled under glare by planar models fitted around it, chained to farther
#      frames; photometric test waived where a frame is under glare; LSTM), aligned-exact (the dataset's
#      exact flow, LSTM: the oracle), aligned-nolstm (as aligned, no LSTM), aligned-lk (direct
#      Lucas-Kanade on the frame model's estimates, the first estimator, LSTM), aligned-learned
#      (Lucas-Kanade on the input refined by the learned flow network, trained first:
#      FLOW_EPOCHS x 250 steps -> RUNS/flow(.onnx); it does not improve on Lucas-Kanade yet)
#                                                                         -> RUNS/ARM(.onnx)
# aligned-tvl1: as aligned, the steps between neighbours by TV-L1 (spade_core::tvl1) instead of
# Lucas-Kanade filled by the motion model; aligned-tvl1-model: TV-L1's steps filled by the model;
# aligned-tvl1-ring: TV-L1's steps with each glare region filled by the plane its ring agrees on;
# aligned-tvl1-direct: TV-L1 from the centre to each neighbour directly, no chain.
# aligned-tvl1-plane: TV-L1's steps with ring planes only where the input is saturated, and the
# centre's saturated pixels moved by the steps' dominant planes composed (seventh session).
# aligned-soft: as aligned, with the neighbours' pixels that fail the flow's checks kept as a soft
# prior (validity 0.9: their score loses 3) instead of masked (spade-train fuse --unchecked).
# BALANCE=1: draw SPADE-2 and SPADE-mini crops equally often and pick the checkpoint by the two
# datasets' mean validation PSNR (spade-train fuse --balance).
# Resumable: finished runs are skipped, unfinished ones continue (--resume); flows are cached
# per sequence. THREADS=N: libtorch threads per run (1 is fastest per core here). RADIUS=R: the
# fusion stage's window is 2R + 1 (default 2: window 5; the sixth session's pilots used 4).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
D2="${DATASET2:-data/spade-2}"
DM="${DATASET:-data/spade-mini}"
RUNS="${RUNS:-runs/aligned}"
FRAME="${FRAME:-models/frame.onnx}"
FLOW_EPOCHS="${FLOW_EPOCHS:-6}"
FUSE_EPOCHS="${FUSE_EPOCHS:-6}"
ARMS="${ARMS:-aligned aligned-exact aligned-nolstm}"
THREADS="${THREADS:-1}"
T="${CARGO_TARGET_DIR:-target}/release"
mkdir -p "$RUNS"
done_run() { [ -f "$1/state.json" ] && grep -Eq "\"epoch\": $2,|\"stopped_early\": true" "$1/state.json"; }
resume() { [ -f "$1/config.json" ] && echo --resume || true; }
MIX=()
[ -f "$DM/manifest.json" ] && MIX=(--mix "$DM")
[ -n "${BALANCE:-}" ] && MIX+=(--balance)

if [ -z "${SKIP_CACHE:-}" ]; then
  scripts/aligned_cache.sh "$D2" "$FRAME" frame-mini
  [ ${#MIX[@]} -gt 0 ] && scripts/aligned_cache.sh "$DM" "$FRAME" frame-mini
fi

if [[ " $ARMS " == *" aligned-learned "* ]]; then
  if ! done_run "$RUNS/flow" "$FLOW_EPOCHS"; then
    "$T/spade-train" flow --data "$D2" --out "$RUNS/flow" --epochs "$FLOW_EPOCHS" --steps 250 --crop 96 --batch 8 \
      --threads "$THREADS" --max-offset 2 --seed 3 $(resume "$RUNS/flow") >> "$RUNS/flow.log" 2>&1
  fi
  [ -f "$RUNS/flow.onnx" ] || "$T/spade-train" export-flow "$RUNS/flow" --out "$RUNS/flow.onnx"
fi

fuse() {
  local name="$1"; shift
  if ! done_run "$RUNS/$name" "$FUSE_EPOCHS"; then
    "$T/spade-train" fuse --data "$D2" "${MIX[@]}" --cache frame-mini --out "$RUNS/$name" --epochs "$FUSE_EPOCHS" --steps 300 \
      --threads "$THREADS" --seed 1 --radius "${RADIUS:-2}" "$@" $(resume "$RUNS/$name") >> "$RUNS/$name.log" 2>&1
  fi
  [ -f "$RUNS/$name.onnx" ] || "$T/spade-train" export-fusion "$RUNS/$name" --out "$RUNS/$name.onnx"
}
for arm in $ARMS; do
  case "$arm" in
    aligned) fuse aligned --flow model ;;
    aligned-exact) fuse aligned-exact --flow exact ;;
    aligned-nolstm) fuse aligned-nolstm --flow model --no-lstm ;;
    aligned-soft) fuse aligned-soft --flow model --unchecked 0.9 ;;
    aligned-tvl1) fuse aligned-tvl1 --flow tvl1 ;;
    aligned-tvl1-model) fuse aligned-tvl1-model --flow tvl1-model ;;
    aligned-tvl1-ring) fuse aligned-tvl1-ring --flow tvl1-ring ;;
    aligned-tvl1-direct) fuse aligned-tvl1-direct --flow tvl1-direct ;;
    aligned-tvl1-plane) fuse aligned-tvl1-plane --flow tvl1-plane ;;
    aligned-lk) fuse aligned-lk --flow estimated ;;
    aligned-learned) fuse aligned-learned --flow learned --flow-run "$RUNS/flow" ;;
    *) echo "aligned.sh: unknown arm $arm" >&2; exit 2 ;;
  esac
done
echo "aligned: done; evaluate with scripts/aligned_eval.sh" >&2
