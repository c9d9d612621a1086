"""How much of the pair's highlight does the model's map find, and how wrong is the output where
it does not? A probe for docs/realworld.md (twenty-second session). Per frame of a split: the
pair's mask (luminance of input - target above 0.1, the training mask); the map's recall (h >=
0.5 over the mask), the mean |output - target| over the mask where h >= 0.5 and where h < 0.5,
and the input's there.

  python map_recall.py DATA SPLIT FRAMES LABEL=MODEL.onnx ...   (the pypeers venv)
"""
import json
import subprocess
import sys

import numpy as np
import onnxruntime as ort


def load(p, w, h):
    r = subprocess.run(["ffmpeg", "-loglevel", "error", "-i", p, "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
                       capture_output=True, check=True).stdout
    return np.frombuffer(r, np.uint8).reshape(h, w, 3).astype(np.float32) / 255


data, split = sys.argv[1], sys.argv[2]
frames = [int(f) for f in sys.argv[3].split(",")]
models = [a.split("=", 1) for a in sys.argv[4:]]
sessions = [(n, ort.InferenceSession(m, providers=["CPUExecutionProvider"])) for n, m in models]
lum = np.array([0.2126, 0.7152, 0.0722], np.float32)
acc = {n: np.zeros(6) for n, _ in models}
for sq in json.load(open(f"{data}/manifest.json"))["sequences"]:
    if sq["split"] != split:
        continue
    w, hh = sq["width"], sq["height"]
    for f in frames:
        x = load(f"{data}/{sq['path']}/specular/{f:04d}.png", w, hh)
        t = load(f"{data}/{sq['path']}/diffuse/{f:04d}.png", w, hh)
        mask = ((x - t) @ lum) > 0.1
        for n, s in sessions:
            d, h = s.run(None, {s.get_inputs()[0].name: x.transpose(2, 0, 1)[None].copy()})
            d = np.clip(d[0].transpose(1, 2, 0), 0, 1)
            found = h[0, 0] >= 0.5
            e = np.abs(d - t).mean(2)
            ei = np.abs(x - t).mean(2)
            a = acc[n]
            a += [mask.sum(), (mask & found).sum(), e[mask & found].sum(), e[mask & ~found].sum(),
                  ei[mask & found].sum(), ei[mask & ~found].sum()]
print(f"{data} {split}, frames {frames}")
print("| model | mask pixels | map's recall | error where found (input's) | where missed (input's) |")
print("|---|---|---|---|---|")
for n, a in acc.items():
    miss = a[0] - a[1]
    print(f"| {n} | {int(a[0])} | {a[1] / a[0]:.3f} | {a[2] / a[1]:.3f} ({a[4] / a[1]:.3f}) | {a[3] / miss:.3f} ({a[5] / miss:.3f}) |")
