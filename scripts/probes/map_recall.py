"""How much of the pair's highlight does the model's map find, and how wrong is the output where
it does not? A probe for docs/realworld.md (twenty-second session). Per frame of a split: the
pair's mask (luminance of input - target above 0.1, the training mask); the map's recall (h >=
0.5 over the mask), the mean |output - target| over the mask where h >= 0.5 and where h < 0.5,
and the input's there.

  python map_recall.py DATA SPLIT FRAMES LABEL=MODEL.onnx ...   (the pypeers venv)
"""
import sys

import numpy as np

from common import LUMA, pairs, run, session

data, split = sys.argv[1], sys.argv[2]
frames = [int(f) for f in sys.argv[3].split(",")]
models = [a.split("=", 1) for a in sys.argv[4:]]
sessions = [(n, session(m)) for n, m in models]
acc = {n: np.zeros(6) for n, _ in models}
for _, _, x, t in pairs(data, split, frames):
    mask = ((x - t) @ LUMA) > 0.1
    for n, s in sessions:
        d, h = run(s, x)
        d = np.clip(d, 0, 1)
        found = h >= 0.5
        e = np.abs(d - t).mean(2)
        ei = np.abs(x - t).mean(2)
        acc[n] += [mask.sum(), (mask & found).sum(), e[mask & found].sum(), e[mask & ~found].sum(),
                   ei[mask & found].sum(), ei[mask & ~found].sum()]
print(f"{data} {split}, frames {frames}")
print("| model | mask pixels | map's recall | error where found (input's) | where missed (input's) |")
print("|---|---|---|---|---|")
for n, a in acc.items():
    miss = a[0] - a[1]
    print(f"| {n} | {int(a[0])} | {a[1] / a[0]:.3f} | {a[2] / a[1]:.3f} ({a[4] / a[1]:.3f}) | {a[3] / miss:.3f} ({a[5] / miss:.3f}) |")
