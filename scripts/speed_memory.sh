#!/usr/bin/env bash
# End-to-end speed (decode to encode) and peak memory of spade-infer's defaults on the real clips
# (scripts/realworld.sh builds them) at 720p, 1080p and 4K, frame and --temporal; with LONG=1 also
# a 10-minute 1080p clip (the cup clip looped to 18000 frames), frame and --temporal (LONG=1
# LONG_METHODS=temporal: the long clip with --temporal only; LONG_ONLY=1: the long clip only).
# Peak RSS from GNU time.
#   CLIPS=data/realworld LONG=1 scripts/speed_memory.sh > docs/speed_memory.md
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
B="${B:-${CARGO_TARGET_DIR:-$REPO/target}/release/spade-infer}"
CLIPS="${CLIPS:-$REPO/data/realworld}"
W="$(mktemp -d)"
trap 'rm -rf "$W"' EXIT
# One scalar or array (digits, comma-separated) of spade-infer's --json by KEY.
jv() { tr -d '\n' < "$1" | sed -n "s/.*\"$2\": *\(\[[^]]*\]\|[^,}]*\).*/\1/p" | tr -d ' []'; }
row() { # CLIP LABEL ARGS...
  local clip=$1 label=$2; shift 2
  /usr/bin/time -f "%e %M" -o "$W/time" "$B" "$clip" -o "$W/out.mp4" --force --json "$@" > "$W/j.json"
  local j="$W/j.json" kb
  read -r _ kb < <(tail -n 1 "$W/time")
  local run skipped tiles
  run=$(jv "$j" tiles_run) skipped=$(jv "$j" tiles_skipped)
  if [ "$run" = null ]; then tiles=-; else tiles="$skipped/$((run + skipped))"; fi
  printf '| %s | %s | %s | %s | %s | %s | %.2f | %.0f | %.0f | %s | %.0f |\n' "$(basename "$clip")" \
    "$(jv "$j" size | tr , x)" "$label" "$(jv "$j" frames)" "$(jv "$j" working_size | tr , x)" \
    "$(jv "$j" backend | tr -d '"')" "$(jv "$j" fps)" "$(jv "$j" ms_per_frame)" "$(jv "$j" model_ms_per_frame)" \
    "$tiles" "$(awk -v k="$kb" 'BEGIN { print k / 1024 }')"
}
echo "| clip | size | method | frames | working size | engine | fps (decode to encode) | ms/frame | in the method | tiles left out | peak RSS (MB) |"
echo "|---|---|---|---|---|---|---|---|---|---|---|"
if [ "${LONG_ONLY:-0}" != 1 ]; then
  for size in 720 1080 2160; do
    for c in cup coffee; do
      row "$CLIPS/${c}_${size}.mp4" frame
      row "$CLIPS/${c}_${size}.mp4" "--temporal (aligned)" --temporal
    done
  done
fi
if [ "${LONG:-0}" = 1 ]; then
  long="$W/cup_10min_1080.mp4"
  ffmpeg -v error -y -stream_loop 600 -i "$CLIPS/cup_1080.mp4" -frames:v 18000 -c:v libx264 -preset ultrafast -crf 20 -pix_fmt yuv420p "$long"
  for m in ${LONG_METHODS:-frame temporal}; do
    if [ "$m" = frame ]; then row "$long" frame; else row "$long" "--temporal (aligned)" --temporal; fi
  done
fi
