"""How far does the highlight map look? A probe (twenty-second session): on a frame of random
texture, change one pixel at distance D (in x) from the centre and see whether the map at the
centre changes; and the same for the output. Prints the largest D that moves each.

  python map_reach.py MODEL.onnx   (the pypeers venv)
"""
import sys

import numpy as np

from common import session

s = session(sys.argv[1])
n = 256
rng = np.random.default_rng(0)
x = (0.3 + 0.4 * rng.random((1, 3, n, n))).astype(np.float32)
x[:, :, n // 2 - 3:n // 2 + 3, n // 2 - 3:n // 2 + 3] = 1.0  # a glint at the centre: a map to move
d0, h0 = s.run(None, {s.get_inputs()[0].name: x})
reach = {"map": 0, "output": 0}
for dist in range(1, n // 2):
    y = x.copy()
    y[:, :, n // 2, n // 2 + dist] = 0.0 if x[0, 0, n // 2, n // 2 + dist] > 0.5 else 1.0
    d, h = s.run(None, {s.get_inputs()[0].name: y})
    if np.abs(h - h0)[0, 0, n // 2, n // 2] > 1e-6:
        reach["map"] = dist
    if np.abs(d - d0)[0, :, n // 2, n // 2].max() > 1e-6:
        reach["output"] = dist
print(f"{sys.argv[1]}: the centre's map moves for a change up to {reach['map']} px away, its output up to {reach['output']} px")
