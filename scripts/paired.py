"""Paired comparisons between methods over the same test sequences (95% bootstrap CI of the mean
per-sequence difference, and how many sequences improve). Reads RESULTS/*/*.jsonl from
spade-report eval; writes markdown to stdout. Part of scripts/results.sh.
  python3 scripts/paired.py RESULTS [A:B ...]   (A:B adds the pair A - B to the default ones)"""
import glob, json, random, sys

results = sys.argv[1] if len(sys.argv) > 1 else "results"
recs = {}
for f in glob.glob(f"{results}/*/*.jsonl"):
    for line in open(f):
        r = json.loads(line)
        if r["kind"] == "sequence":
            recs.setdefault(r["method"], {})[r["sequence"]] = r

def paired(a, b, key):
    d = [recs[a][s][key] - recs[b][s][key] for s in recs[a]
         if s in recs[b] and isinstance(recs[a][s][key], float) and isinstance(recs[b][s][key], float)]
    rng = random.Random(1)
    ms = sorted(sum(rng.choice(d) for _ in d) / len(d) for _ in range(2000))
    return sum(d) / len(d), ms[49], ms[1949], sum(x > 0 for x in d), len(d)

pairs = [("frame", "identity"), ("temporal", "identity"), ("temporal", "frame"),
         ("temporal", "temporal-nolstm"), ("temporal-nolstm", "frame")]
# Extra temporal variants in the results (e.g. a try's `temporal-conv3d`), against frame and nolstm.
pairs += [(m, b) for m in sorted(recs) if m.startswith("temporal-") and m != "temporal-nolstm"
          and not m.startswith("temporal-w") and "-openvino-" not in m for b in ("frame", "temporal-nolstm")]
# Extra frame variants (e.g. a try's `frame-w48`), against identity and the shipped frame model.
pairs += [(m, b) for m in sorted(recs) if m.startswith("frame-") and "-openvino-" not in m for b in ("identity", "frame")]
# A model run by another engine (OpenVINO, f32 or bf16) against the same model in ONNX Runtime:
# what the faster arithmetic costs.
pairs += [(m, m.split("-openvino-")[0]) for m in sorted(recs) if "-openvino-" in m]
for arg in sys.argv[2:]:
    a, sep, b = arg.partition(":")
    if not sep or a not in recs or b not in recs:
        sys.exit(f"paired.py: {arg}: expected A:B, two methods with results in {results} (have: {', '.join(sorted(recs))})")
    pairs.append((a, b))
keys = [("psnr", "PSNR (dB)", True), ("ssim", "SSIM", True), ("temporal_consistency_vs_target", "TC vs target", False),
        ("warping_error", "warping error", False), ("highlight_error", "highlight error", False)]
print("| A - B | " + " | ".join(k[1] for k in keys) + " |")
print("|---|" + "---|" * len(keys))
for a, b in pairs:
    if a not in recs or b not in recs:
        continue
    cells = []
    for key, _, up in keys:
        m, lo, hi, wins, n = paired(a, b, key)
        better = wins if up else n - wins
        cells.append(f"{m:+.4f} [{lo:+.4f}, {hi:+.4f}], A better on {better}/{n}")
    print(f"| {a} - {b} | " + " | ".join(cells) + " |")
