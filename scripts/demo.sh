#!/usr/bin/env bash
# The demo behind `make demo`. It says plainly what this checkout can and cannot run yet.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${CARGO_TARGET_DIR:-$REPO/target}/release/spade-infer"
OUT="$REPO/out/demo"
mkdir -p "$OUT"

CLIP="$REPO/assets/demo/input.mp4"
if [ ! -f "$CLIP" ]; then
  echo "demo: no rendered demo clip in assets/demo/ yet (it lands with the trained models, issue 7)."
  echo "demo: using an ffmpeg test pattern instead, only to exercise the video path."
  CLIP="$OUT/testsrc.mp4"
  [ -f "$CLIP" ] || ffmpeg -v error -nostdin -y -f lavfi -i testsrc2=size=256x256:rate=30 -frames:v 60 \
      -c:v libx264 -pix_fmt yuv420p "$CLIP"
fi

echo "demo: spade-infer $CLIP --temporal"
if "$BIN" "$CLIP" --temporal -o "$OUT/temporal.mp4" --force; then
  echo "demo: temporal output written to $OUT/temporal.mp4"
else
  echo "demo: the temporal model cannot run yet (message above): no trained model exists in models/."
  echo "demo: running the identity baseline (output = input) through the same decode/encode path:"
  "$BIN" "$CLIP" --method identity -o "$OUT/identity.mp4" --force
  echo "demo: identity output written to $OUT/identity.mp4 (not highlight removal: a pass-through baseline)"
fi
