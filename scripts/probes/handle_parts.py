"""The handle's colour taken apart (docs/realworld.md, twenty-second session): the model run once
at working resolution on a frame (the area-downscaled PNG), and over a crop the input, the output
x + h delta, the map h, the whole correction x + delta (as if h were 1) and x + delta min(1, h /
0.5); a zoom of the five written as a PNG.

  python handle_parts.py MODEL.onnx FRAME.png WORK_W WORK_H X0 Y0 X1 Y1 OUT.png
  (crop in working pixels, end exclusive; needs numpy, onnxruntime, ffmpeg: the pypeers venv)
"""
import sys

import numpy as np

from common import read_png, run, session, write_png

model, frame, ww, wh, x0, y0, x1, y1, out = sys.argv[1:10]
ww, wh, x0, y0, x1, y1 = map(int, (ww, wh, x0, y0, x1, y1))
x = read_png(frame, ww, wh, vf=f"scale={ww}:{wh}:flags=area")
d, h = run(session(model), x)
h = h[..., None]
parts = {
    "input": x,
    "output": np.clip(d, 0, 1),
    "map": np.repeat(h, 3, 2),
    "x + delta": np.clip(x + (d - x) / np.maximum(h, 1e-3), 0, 1),
    "x + delta min(1, h/0.5)": np.clip(x + (d - x) / np.maximum(h, 0.5), 0, 1),
}
c = (slice(y0, y1), slice(x0, x1))
for n, p in parts.items():
    print(f"{n:24s} {np.round(p[c].reshape(-1, 3).mean(0), 3)}")
pad = 12
zoom = np.concatenate([p[max(y0 - pad, 0):y1 + pad, max(x0 - pad, 0):x1 + pad] for p in parts.values()], 1)
zoom = np.repeat(np.repeat(zoom, 12, 0), 12, 1)
write_png(out, zoom)
