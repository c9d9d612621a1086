#!/usr/bin/env bash
# SPADE-2 contact sheets, one per scene family: rows input | target, every 3rd frame, of the
# sequence of that family (in SPLITS) with the most recoverable glare (saturated share times
# the share recoverable within +-8 frames); metals left out (their target is a re-rendering).
#   scripts/contact_sheet_2.sh data/spade-2 docs [SPLITS=test,heldout]
set -euo pipefail
DATA="$1"; OUT="$2"; SPLITS="${3:-test,heldout}"
T="$(mktemp -d)"; trap 'rm -rf "$T"' EXIT
python3 - "$DATA" "$SPLITS" > "$T/pick.txt" <<'PY'
import json, sys
m = json.load(open(sys.argv[1] + "/manifest.json"))
splits = sys.argv[2].split(",")
best = {}
for s in m["sequences"]:
    if s["split"] not in splits or "glare" not in s or s["material"] == "metallic":
        continue
    g = s["glare"]
    score = g["saturated"] * g["recoverable_8"]
    if s["scene"] not in best or score > best[s["scene"]][0]:
        best[s["scene"]] = (score, s)
for scene, (score, s) in sorted(best.items()):
    g = s["glare"]
    print(scene, s["path"], s["split"], "%.1f" % (100 * g["saturated"]), "%.0f" % (100 * g["recoverable_8"]))
PY
while read -r scene path split sat rec; do
  for sub in specular diffuse; do
    ffmpeg -v error -nostdin -y -framerate 30 -i "$DATA/$path/$sub/%04d.png" \
      -vf "select='not(mod(n\,3))',tile=7x1:padding=2:color=white" -frames:v 1 "$T/$sub.png"
  done
  ffmpeg -v error -nostdin -y -i "$T/specular.png" -i "$T/diffuse.png" -filter_complex vstack=inputs=2 -q:v 2 "$OUT/spade2_contact_$scene.jpg"
  echo "$OUT/spade2_contact_$scene.jpg: $path ($split), $sat% of the object saturated, $rec% of it recoverable within +-8 frames (rows: input, target; frames 1, 4, 7, ...)"
done < "$T/pick.txt"
