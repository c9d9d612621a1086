"""An ORACLE bound, not a method: per sequence, take one method's results on metallic objects and
another's on every other class, choosing by the dataset's ground-truth material label (which a user
does not have). Writes RESULTS_OUT/DATASET_ID/LABEL.jsonl for spade-report, so the bound is
reported with the same bootstrap as everything else (docs/results.md, try 16).
  python3 scripts/oracle_route.py RESULTS_IN METAL_METHOD OTHER_METHOD RESULTS_OUT LABEL"""
import glob, json, os, sys

src, metal, other, out, label = sys.argv[1:6]
for d in sorted(glob.glob(f"{src}/*/")):
    ds = os.path.basename(os.path.dirname(d))
    files = {m: f"{d}{m}.jsonl" for m in (metal, other)}
    if not all(os.path.exists(f) for f in files.values()):
        sys.exit(f"oracle_route.py: {d}: need {metal}.jsonl and {other}.jsonl")
    recs = {m: [json.loads(line) for line in open(f)] for m, f in files.items()}
    material = {r["sequence"]: r["material"] for r in recs[other] if r["kind"] == "sequence"}
    os.makedirs(f"{out}/{ds}", exist_ok=True)
    n = 0
    with open(f"{out}/{ds}/{label}.jsonl", "w") as w:
        for m in (metal, other):
            for r in recs[m]:
                if (material.get(r["sequence"]) == "metallic") == (m == metal):
                    if r["kind"] == "sequence":
                        r = dict(r, method=label, method_id=f"oracle:{metal}|{other}")
                        n += 1
                    w.write(json.dumps(r) + "\n")
    print(f"{out}/{ds}/{label}.jsonl: {n} sequences")
