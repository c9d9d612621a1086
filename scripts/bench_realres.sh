#!/usr/bin/env bash
# spade-infer at real resolutions against the Python pipeline a user would write (imageio-ffmpeg +
# numpy + onnxruntime, scripts/peers/ort_pipeline.py), same clip, same model file, same threads,
# in one run, alternating: OpenCV's real cup clip (scripts/realworld.sh) enlarged to 720p and
# 1080p, FRAMES frames. spade-infer runs as a user runs it (defaults: working resolution, sparse
# tiles, the automatic engine) and, as the like-for-like baseline, on the full frame with ONNX
# Runtime (--backend ort --scale 1 --dense); Python runs the model on the full frame.
# Writes OUT/realres.jsonl and prints a markdown table (ratios against Python in the same run).
#   PY=python-with-onnxruntime OUT=out/bench-realres FRAMES=5 REPS=2 scripts/bench_realres.sh
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
DEPS="${SPADE_DEPS:-$HOME/.cache/spade}"
OUT="${OUT:-out/bench-realres}"
THREADS="${THREADS:-2}"
REPS="${REPS:-2}"
FRAMES="${FRAMES:-5}"
mkdir -p "$OUT"
if [ -z "${PY:-}" ]; then
  # A light venv with only what the Python pipeline imports (the ONNX Runtime wheel the bootstrap
  # already fetched, pinned numpy and imageio-ffmpeg).
  V="$DEPS/pyort"
  SPEC="numpy==2.4.6 imageio-ffmpeg==0.8.2 onnxruntime-1.31.1"
  if [ "$(cat "$V/.ok" 2>/dev/null)" != "$SPEC" ]; then
    python3 -m venv "$V"
    PIP_ROOT_USER_ACTION=ignore "$V/bin/pip" install -q --disable-pip-version-check numpy==2.4.6 imageio-ffmpeg==0.8.2 \
      "$DEPS/wheels/onnxruntime-1.31.1-cp311-cp311-manylinux_2_28_x86_64.whl"
    echo "$SPEC" > "$V/.ok"
  fi
  PY="$V/bin/python"
fi
CLIPS="${CLIPS:-data/realworld}"
[ -f "$CLIPS/cup_480.mp4" ] || CLIPS_ONLY=1 bash scripts/realworld.sh
J="$OUT/realres.jsonl"
: > "$J"
for size in 720 1080; do
  clip="$OUT/cup_${size}_${FRAMES}f.mp4"
  ffmpeg -v error -y -i "$CLIPS/cup_${size}.mp4" -frames:v "$FRAMES" -c:v libx264 -crf 16 -pix_fmt yuv420p "$clip"
  for model in frame temporal; do
    t=(); [ "$model" = temporal ] && t=(--method temporal --window 8 --overlap 0)
    for rep in $(seq "$REPS"); do
      a=$(date +%s.%N)
      target/release/spade-infer "$clip" -o "$OUT/rs.mp4" --model "models/$model.onnx" --threads "$THREADS" "${t[@]}" --force --json > "$OUT/rs.json"
      b=$(date +%s.%N)
      # The temporal window of 8 full frames is over one call's pixel budget: tiles of 512, as the
      # refusal says.
      full=(); [ "$model" = temporal ] && full=(--tile 512)
      target/release/spade-infer "$clip" -o "$OUT/rs_full.mp4" --model "models/$model.onnx" --threads "$THREADS" "${t[@]}" \
        --backend ort --scale 1 --dense "${full[@]}" --force --json > "$OUT/rs_full.json"
      c=$(date +%s.%N)
      # Python's temporal window of 8 at 1080p (16.6M pixels in one call) exhausts 24 GB here
      # (measured on this model family): with more than 3 frames it is not run.
      if [ "$model" = temporal ] && [ "$size" = 1080 ] && [ "$FRAMES" -gt 3 ]; then d=$c; else
        "$PY" scripts/peers/ort_pipeline.py "$clip" "$OUT/py.mp4" "models/$model.onnx" "$THREADS" 8 > "$OUT/py.json"
        d=$(date +%s.%N)
      fi
      python3 - "$OUT" "$a" "$b" "$c" "$d" "$model" "$size" "$rep" >> "$J" <<'PYEOF'
import json, sys, os
o = sys.argv[1]
rs, full = (json.load(open(os.path.join(o, f))) for f in ["rs.json", "rs_full.json"])
a, b, c, d = map(float, sys.argv[2:6])
print(json.dumps({"model": sys.argv[6], "height": int(sys.argv[7]), "rep": int(sys.argv[8]), "frames": rs["frames"],
                  "spade_default_s": b - a, "spade_full_ort_s": c - b, "python_full_s": (d - c) if d > c else None,
                  "spade_default_backend": rs["backend"], "working_size": rs["working_size"]}))
PYEOF
      tail -1 "$J" >&2
    done
  done
done
python3 - "$J" <<'PYEOF'
import json, sys, statistics as st
rows = [json.loads(l) for l in open(sys.argv[1])]
print("| clip | model | frames | spade-infer default: s (fps) | spade-infer --backend ort --scale 1 --dense: s | Python onnxruntime pipeline: s | default vs Python | full-frame ort vs Python |")
print("|---|---|---|---|---|---|---|---|")
for key in sorted({(r["height"], r["model"]) for r in rows}):
    rs = [r for r in rows if (r["height"], r["model"]) == key]
    m = lambda k: st.median(r[k] for r in rs)
    n = rs[0]["frames"]
    head = (f"| cup {key[0]}p | {key[1]} | {n} | {m('spade_default_s'):.2f} ({n / m('spade_default_s'):.1f} fps; {rs[0]['spade_default_backend']}, "
            f"{rs[0]['working_size'][0]}x{rs[0]['working_size'][1]}) | {m('spade_full_ort_s'):.1f} | ")
    if rs[0]["python_full_s"] is None:
        print(head + "not run (over 24 GB) | - | - |")
    else:
        print(head + f"{m('python_full_s'):.1f} | {m('python_full_s') / m('spade_default_s'):.1f}x faster | {m('python_full_s') / m('spade_full_ort_s'):.2f}x |")
PYEOF
