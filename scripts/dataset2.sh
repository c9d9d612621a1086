#!/usr/bin/env bash
# SPADE-2 (make dataset-2 runs this in the background; rerun to resume, any part at any time).
#   DATASET2=data/spade-2 SEQUENCES2=120 FRAMES2=20 SHARD=I/N scripts/dataset2.sh
# 1. The main set: SEQUENCES2 sequences x FRAMES2 frames at 256x256, 16 samples, flow, camera
#    artefacts on the input; splits 70/10/10/10 train/val/test/heldout by object, the heldout
#    split lit and textured only by the held-out quarter of the worlds, photographs and fonts.
# 2. The real-resolution check: 4 sequences of another seed at 1024x1024 ($DATASET2-large) and
#    the same 4 scenes at 512x512 and 256x256 ($DATASET2-large-512, -large-256), 12 frames each
#    (measured here: 56, 14 and 2.4 s per frame pair).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${CARGO_TARGET_DIR:-$REPO/target}/release/spade-datagen"
D="${DATASET2:-data/spade-2}"
N="${SEQUENCES2:-120}"
F="${FRAMES2:-20}"
SH=()
[ -n "${SHARD:-}" ] && SH=(--shard "$SHARD")
echo "dataset-2: $D, $N sequences x $F frames at 256x256 ($(date -u +%FT%TZ))"
"$BIN" render --preset spade-2 --out "$D" --sequences "$N" --frames "$F" "${SH[@]}"
"$BIN" render --preset spade-2 --out "$D-large" --sequences 4 --frames 12 --res 1024 --seed 1 "${SH[@]}"
"$BIN" render --preset spade-2 --out "$D-large-512" --sequences 4 --frames 12 --res 512 --seed 1 "${SH[@]}"
"$BIN" render --preset spade-2 --out "$D-large-256" --sequences 4 --frames 12 --res 256 --seed 1 "${SH[@]}"
if [ -z "${SHARD:-}" ]; then
  for d in "$D" "$D-large" "$D-large-512" "$D-large-256"; do "$BIN" check "$d"; done
fi
echo "dataset-2: done ($(date -u +%FT%TZ))"
