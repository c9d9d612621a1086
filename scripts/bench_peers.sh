#!/usr/bin/env bash
# make bench-peers: SPADE against the tools a user would pick instead, in one run, on this machine.
#   metrics     spade-metrics vs scikit-image (PSNR, SSIM both forms; equal values required)
#   session     spade-infer's ONNX Runtime session vs Python onnxruntime (same file, input, threads);
#               the same file in spade-infer's OpenVINO engine, f32 and bf16
#   end to end  spade-infer CLI (ONNX Runtime, OpenVINO f32, OpenVINO bf16) vs imageio-ffmpeg + numpy +
#               onnxruntime (decode, model, encode)
#   training    a tch step vs the same PyTorch step (same network, weights, batch, threads)
#   the limit   sgemm peak (libtorch MKL) and the achieved fraction during inference
# Results: out/bench-peers/*.json and docs/performance_tables.md (generated). THREADS (default 2)
# is the thread count for inference; training steps use 1 thread, as make train does.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
JOBS="${JOBS:-2}"
THREADS="${THREADS:-2}"
REPS="${REPS:-3}"
# Absolute: cargo runs each bench binary in its own package folder.
OUT="${OUT:-out/bench-peers}"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
bash scripts/bootstrap.sh peers
PY="${SPADE_DEPS:-$HOME/.cache/spade}/pypeers/bin/python"
log() { echo "bench-peers: $*" >&2; }

cargo build --release -j "$JOBS" -p spade-infer
cargo bench -j "$JOBS" --no-run -p spade-metrics -p spade-infer -p spade-train 2>/dev/null || true

log "metrics: spade-metrics vs scikit-image"
cargo bench -q -j "$JOBS" -p spade-metrics --bench peers -- "$OUT" 20
"$PY" scripts/peers/metrics.py "$OUT" 20

log "session: spade-infer vs Python onnxruntime ($THREADS threads)"
cargo bench -q -j "$JOBS" -p spade-infer --bench peers -- "$OUT" "$THREADS" 10
"$PY" scripts/peers/ort_session.py "$OUT"

log "end to end: spade-infer vs imageio-ffmpeg + numpy + onnxruntime"
[ -f "$OUT/demo512.mp4" ] || ffmpeg -loglevel error -y -i assets/demo/input.mp4 -vf scale=512:512:flags=bicubic \
  -c:v libx264 -preset medium -crf 18 -pix_fmt yuv420p "$OUT/demo512.mp4"
E2E="$OUT/e2e.jsonl"
# spade JSON ARGS...: one spade-infer run of the loop's clip and model (reads $clip, $model, $extra).
spade() {
  local json=$1; shift
  target/release/spade-infer "$clip" -o "$OUT/rs_$model.mp4" --model "models/$model.onnx" \
    --threads "$THREADS" "${extra[@]}" "$@" --force --quiet --json > "$json"
}
# Per repetition: spade-infer on ONNX Runtime (the default), on OpenVINO f32 and bf16, then Python.
: > "$E2E"
for spec in "frame 256 assets/demo/input.mp4" "frame 512 $OUT/demo512.mp4" "temporal 256 assets/demo/input.mp4"; do
  set -- $spec
  model=$1 size=$2 clip=$3
  for rep in $(seq "$REPS"); do
    # Alternate them so that drifting machine load hits all alike.
    if [ "$model" = temporal ]; then extra=(--method temporal --window 8 --overlap 0); else extra=(); fi
    t0=$(date +%s.%N)
    # The full frame on each engine, as the Python pipeline does (spade-infer's defaults, working
    # resolution and the automatic engine, are measured at 720p/1080p by scripts/bench_realres.sh).
    spade "$OUT/rs.json" --backend ort --scale 1 --dense
    t1=$(date +%s.%N)
    spade "$OUT/rs_ov32.json" --backend openvino --precision f32 --scale 1 --dense
    t2=$(date +%s.%N)
    spade "$OUT/rs_ov16.json" --backend openvino --precision bf16 --scale 1 --dense
    t3=$(date +%s.%N)
    "$PY" scripts/peers/ort_pipeline.py "$clip" "$OUT/py_$model.mp4" "models/$model.onnx" "$THREADS" 8 > "$OUT/py.json"
    t4=$(date +%s.%N)
    "$PY" - "$OUT" "$t0" "$t1" "$t2" "$t3" "$t4" "$model" "$size" "$rep" >> "$E2E" <<'PYEOF'
import json, sys, os
d = sys.argv[1]
rs, o32, o16, py = (json.load(open(os.path.join(d, f))) for f in ["rs.json", "rs_ov32.json", "rs_ov16.json", "py.json"])
t = list(map(float, sys.argv[2:7]))
print(json.dumps({"model": sys.argv[7], "size": int(sys.argv[8]), "rep": int(sys.argv[9]), "frames": rs["frames"],
                  "rust_wall_s": t[1] - t[0], "rust_ov32_wall_s": t[2] - t[1], "rust_ov16_wall_s": t[3] - t[2],
                  "python_wall_s": t[4] - t[3],
                  "rust_model_ms_per_frame": rs["model_ms_per_frame"], "rust_ov32_model_ms_per_frame": o32["model_ms_per_frame"],
                  "rust_ov16_model_ms_per_frame": o16["model_ms_per_frame"], "python_model_ms_per_frame": py["model_ms_per_frame"]}))
PYEOF
    tail -1 "$E2E" >&2
  done
done

log "real resolutions: spade-infer's defaults vs the Python pipeline at 720p and 1080p"
PY="$PY" OUT="$OUT" THREADS="$THREADS" REPS="$REPS" bash scripts/bench_realres.sh

log "training step: tch vs PyTorch (1 thread), and the sgemm peak"
cargo bench -q -j "$JOBS" -p spade-train --bench peers -- "$OUT" 1 10
"$PY" scripts/peers/torch_step.py "$OUT" 1 10

"$PY" scripts/peers/report.py "$OUT" > docs/performance_tables.md
log "wrote docs/performance_tables.md"
