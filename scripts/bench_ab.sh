#!/usr/bin/env bash
# Two spade-infer builds on the same clip, runs alternated (A B A B ...) in one session so that the
# machine's drift falls on both: fps of each run, the medians and their ratio B / A.
#   scripts/bench_ab.sh OLD/spade-infer NEW/spade-infer CLIP [ROUNDS] -- [spade-infer args...]
# e.g. a build of the previous commit against this one:
#   git worktree add /tmp/old HEAD~1 && (cd /tmp/old && CARGO_TARGET_DIR=/tmp/old-target cargo build --release -p spade-infer)
#   scripts/bench_ab.sh /tmp/old-target/release/spade-infer target/release/spade-infer data/realworld/box_1080.mp4 3 -- --temporal
set -euo pipefail
A="$1"; B="$2"; CLIP="$3"; ROUNDS="${4:-3}"
shift 4 || true
[ "${1:-}" = "--" ] && shift
T="$(mktemp -d)"; trap 'rm -rf "$T"' EXIT
fa=(); fb=()
fps() { "$1" "$CLIP" -o "$T/out.mp4" --force --json "${@:2}" | python3 -c 'import json,sys; print(json.load(sys.stdin)["fps"])'; }
for r in $(seq "$ROUNDS"); do
  a="$(fps "$A" "$@")"; b="$(fps "$B" "$@")"
  echo "round $r: A $a fps, B $b fps"
  fa+=("$a"); fb+=("$b")
done
python3 - "${fa[*]}" "${fb[*]}" <<'PY'
import statistics, sys
a = [float(x) for x in sys.argv[1].split()]; b = [float(x) for x in sys.argv[2].split()]
ma, mb = statistics.median(a), statistics.median(b)
print(f"median A {ma:.2f} fps, B {mb:.2f} fps, B / A {mb / ma:.3f}; per round B / A: " + ", ".join(f"{y / x:.3f}" for x, y in zip(a, b)))
PY
