"""A contact sheet of what the highlight map finds (docs/spade2_map_sheet.jpg): for the first six
sequences of a split, frame 5: input | target | the pair's mask (luminance of input - target
above 0.1, the training mask) | the model's map | the model's output. A probe, twenty-second
session.

  python map_sheet.py DATA SPLIT MODEL.onnx OUT.png   (the pypeers venv)
"""
import sys

import numpy as np

from common import LUMA, pairs, run, session, write_png

data, split, model, out = sys.argv[1:5]
s = session(model)
rows = []
for q, _, x, t in pairs(data, split, [5], sequences=6):
    d, h = run(s, x)
    m = ((x - t) @ LUMA > 0.1).astype(np.float32)
    rows.append(np.concatenate([x, t, np.repeat(m[..., None], 3, 2), np.repeat(h[..., None], 3, 2), np.clip(d, 0, 1)], 1))
    recall = (h >= 0.5)[m > 0].mean() if m.sum() else 0
    print(q["id"], q.get("scene", "-"), q["material"], f"mask {m.mean():.3f}", f"recall {recall:.3f}")
write_png(out, np.concatenate(rows, 0))
