#!/usr/bin/env bash
# The aligned model's training input: the frame model's highlight-free estimate and highlight map
# of every frame of a dataset (all splits), written as DATA/cache/NAME/SEQ/{estimate,highlight}/
# by spade-infer (--backend auto: OpenVINO bf16 where the CPU has bf16 units, else ONNX Runtime
# f32; ENGINE="--backend ort" forces the latter).
# Usage: scripts/aligned_cache.sh DATA FRAME_MODEL.onnx NAME. Resumable: finished sequences are
# skipped (their highlight folder holds every frame).
set -euo pipefail
DATA="$1"; MODEL="$2"; NAME="$3"
BIN="${CARGO_TARGET_DIR:-target}/release/spade-infer"
ENGINE="${ENGINE:---backend auto}"
OUT="$DATA/cache/$NAME"
mkdir -p "$OUT"
for seq in "$DATA"/seq_*/; do
  s="$(basename "$seq")"
  n="$(ls "$seq/specular" | wc -l)"
  if [ -d "$OUT/$s/highlight" ] && [ "$(ls "$OUT/$s/highlight" | wc -l)" = "$n" ]; then continue; fi
  rm -rf "$OUT/$s"; mkdir -p "$OUT/$s"
  # shellcheck disable=SC2086
  # At the frames' own size and on every tile, as the aligned method runs its frame model in
  # evaluation (spade-infer's defaults would reduce frames to the model's training side).
  "$BIN" "$seq/specular" --model "$MODEL" -o "$OUT/$s/estimate" --mask-out "$OUT/$s/highlight" --scale 1 --dense $ENGINE --threads 1 -q
done
echo "aligned_cache: $OUT done ($(ls "$OUT" | wc -l) sequences)" >&2
