"""How much of a split's white glare is the world behind the scene? A probe (twenty-seventh
session): over every 4th frame of each sequence, the pixels saturated in every channel (at
`motion::SATURATED`, 250/255), widened by 4 px as the aligned model's glare gate takes them,
and the share of them in 4-connected regions that touch an edge of the frame (what
`align::Gate::enclosed` leaves out). Prints the split's share, then per sequence with any:
id, scene family, widened white pixels, share touching an edge.

  python glare_edge_share.py data/spade-2g train   (numpy, pillow, scipy)
"""
import glob
import json
import sys

import numpy as np
from PIL import Image
from scipy import ndimage

SATURATED = 250.0 / 255.0
WIDEN = 4

root, split = sys.argv[1], sys.argv[2]
manifest = json.load(open(f"{root}/manifest.json"))
total = edge = 0
rows = []
for s in manifest["sequences"]:
    if s["split"] != split:
        continue
    a = b = 0
    for f in sorted(glob.glob(f"{root}/{s['id']}/specular/*.png"))[::4]:
        x = np.asarray(Image.open(f).convert("RGB"), dtype=np.float32) / 255
        white = ndimage.binary_dilation((x >= SATURATED).all(2), iterations=WIDEN)
        lab, n = ndimage.label(white)  # 4-connected
        if n == 0:
            continue
        touching = set(np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))) - {0}
        a += white.sum()
        b += np.isin(lab, list(touching)).sum()
    total += a
    edge += b
    scene = s.get("scene")
    family = scene.get("family") if isinstance(scene, dict) else scene
    if a:
        rows.append((s["id"], family, a, b / a))
print(f"{split}: {edge / max(total, 1):.3f} of {total} widened white-glare pixels touch an edge")
for r in rows:
    print(*r[:3], f"{r[3]:.3f}")
