#!/usr/bin/env bash
# Contact sheet of one dataset sequence: rows input | frame | temporal | ground truth, every 4th frame.
#   scripts/contact_sheet.sh data/spade-mini/seq_00012 docs/contact_seq_00012.png
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${CARGO_TARGET_DIR:-$REPO/target}/release"
SEQ="$1"; OUTPNG="$2"
T="$(mktemp -d)"; trap 'rm -rf "$T"' EXIT
"$BIN/spade-infer" "$SEQ/specular" -o "$T/frame" --method frame -q
"$BIN/spade-infer" "$SEQ/specular" -o "$T/temporal" --temporal -q
i=0
for d in "$SEQ/specular" "$T/frame" "$T/temporal" "$SEQ/diffuse"; do
  ffmpeg -v error -nostdin -y -framerate 30 -i "$d/%04d.png" -vf "select='not(mod(n\,4))',tile=8x1" -frames:v 1 "$T/row$i.png"
  i=$((i+1))
done
ffmpeg -v error -nostdin -y -i "$T/row0.png" -i "$T/row1.png" -i "$T/row2.png" -i "$T/row3.png" -filter_complex vstack=inputs=4 "$OUTPNG"
echo "contact sheet: $OUTPNG (rows: input, frame, temporal, ground truth; every 4th frame)"
