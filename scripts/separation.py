"""What it would take for METHOD's 95% interval to clear BASELINE's (issue 7's "non-overlapping
intervals"): for PSNR and SSIM, both intervals as measured, then the smallest value v such that
METHOD, with its score on every sequence of material class CLASS raised to at least v (the rest as
measured), has its interval's lower end above BASELINE's upper end. A what-if on the results, not a
result: it says how good a model must get on that class, not that any model does.
The bootstrap is spade-report's, draw for draw (SplitMix64 seeded 0x5eed5eed, 2000 resamples over
sequences in results-file order, percentile ends): the measured intervals equal its tables'.
  python3 scripts/separation.py RESULTS [METHOD [BASELINE [CLASS]]]   (frame identity metallic)"""
import glob, json, math, sys

args = sys.argv[1:] + [None] * 4
results, method, base, cls = args[0], args[1] or "frame", args[2] or "identity", args[3] or "metallic"
if results is None:
    sys.exit(__doc__)
recs = {}  # method -> sequence -> record, in spade-report's order (sorted files, then file order)
for f in sorted(glob.glob(f"{results}/*/*.jsonl")):
    for line in open(f):
        r = json.loads(line)
        if r["kind"] == "sequence":
            recs.setdefault(r["method"], {})[r["sequence"]] = r
for m in (method, base):
    if m not in recs:
        sys.exit(f"separation.py: {results}: no sequence records of method {m!r} (have: {', '.join(sorted(recs))})")
seqs = [s for s in recs[method] if s in recs[base]]
members = [s for s in seqs if recs[base][s]["material"] == cls]
if not members:
    sys.exit(f"separation.py: {results}: no sequence of class {cls!r} scored by both {method} and {base}")


M64 = (1 << 64) - 1


def interval(values):
    """spade_metrics::report::bootstrap_mean's interval, with spade_core::rng::Rng (SplitMix64)."""
    state, n, means = 0x5EED5EED, len(values), []
    for _ in range(2000):
        total = 0.0
        for _ in range(n):
            state = (state + 0x9E3779B97F4A7C15) & M64
            z = state
            z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
            z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
            total += values[(z ^ (z >> 31)) % n]
        means.append(total / n)
    means.sort()
    return means[49], means[1949]


def mean(v):
    return sum(v) / len(v)


print(f"{results}: {method} against {base}, {len(seqs)} sequences, {len(members)} of class {cls}\n")
print(f"| metric | {base} | {method} | apart? | {cls}: {base} mean | {cls}: {method} mean "
      f"| {method}'s {cls} needed for apart intervals |")
print("|---|---|---|---|---|---|---|")
for key, step, top, scale in (("psnr", 0.002, 60.0, 100), ("ssim", 0.0001, 1.0, 1000)):
    # Each method's values in its own file's order, as spade-report bootstraps them.
    b = [r[key] for s, r in recs[base].items() if s in recs[method]]
    m = [recs[method][s][key] for s in seqs]
    (blo, bhi), (mlo, mhi) = interval(b), interval(m)
    def clears(v):
        raised = [max(recs[method][s][key], v) if s in members else recs[method][s][key] for s in seqs]
        return interval(raised)[0] > bhi

    # Every resample's mean grows with v (the draws are the same for every v): bisect.
    need, lo, hi = None, min(recs[method][s][key] for s in members), top
    if mlo <= bhi and clears(hi):
        while hi - lo > step:
            mid = (lo + hi) / 2
            lo, hi = (lo, mid) if clears(mid) else (mid, hi)
        need = math.ceil(hi * scale) / scale  # rounded up, so that the printed value suffices
    fmt = "{:.2f}" if key == "psnr" else "{:.3f}"
    ci = ("{:.2f} [{:.2f}, {:.2f}]" if key == "psnr" else "{:.4f} [{:.4f}, {:.4f}]").format
    print(f"| {key.upper()} | {ci(mean(b), blo, bhi)} | {ci(mean(m), mlo, mhi)} "
          f"| {'yes' if mlo > bhi else 'no'} | {fmt.format(mean([recs[base][s][key] for s in members]))} "
          f"| {fmt.format(mean([recs[method][s][key] for s in members]))} "
          f"| {'already' if mlo > bhi else (fmt.format(need) if need is not None else 'not reachable by that class alone')} |")
