"""Golden PSNR and SSIM values from scikit-image 0.26, for spade-metrics' tests.

Run from this folder with a venv holding scikit-image==0.26.0:
    python make_golden.py
It writes the 8-bit PNG pairs it scores and golden.json. Inputs are 8-bit so that both sides see
exactly the same values (v / 255).
"""
import json
import numpy as np
import skimage
from skimage import data, io
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

assert skimage.__version__.startswith("0.26"), skimage.__version__
rng = np.random.default_rng(20261213)
cases = {}


def add(name, a, b):
    a = np.clip(np.asarray(a), 0, 255).astype(np.uint8)
    b = np.clip(np.asarray(b), 0, 255).astype(np.uint8)
    cases[name] = (a, b)


# Random images, a smooth image with noise, odd sizes.
add("random_48x40", rng.integers(0, 256, (40, 48, 3)), rng.integers(0, 256, (40, 48, 3)))
yy, xx = np.mgrid[0:64, 0:64]
smooth = np.stack([xx * 4, yy * 4, (xx + yy) * 2], axis=2).astype(float)
add("smooth_noise_64", smooth, smooth + rng.normal(0, 6, smooth.shape))
add("odd_13x9", rng.integers(0, 256, (9, 13, 3)), rng.integers(0, 256, (9, 13, 3)))
# Edge cases: the smallest frame the 7x7 window takes, constants, black vs white.
add("window_7x7", rng.integers(0, 256, (7, 7, 3)), rng.integers(0, 256, (7, 7, 3)))
add("constant_pair", np.full((16, 16, 3), 128), np.full((16, 16, 3), 200))
add("constant_vs_random", np.full((16, 16, 3), 90), rng.integers(0, 256, (16, 16, 3)))
add("black_vs_white", np.zeros((16, 16, 3)), np.full((16, 16, 3), 255))
add("identical_random", *(2 * [rng.integers(0, 256, (20, 24, 3))]))
# A real photograph with highlights: coffee(), halved; once with its highlights clipped away
# (what a remover might do) and once with sensor-like noise.
coffee = data.coffee()[::2, ::2].astype(float)
gray = coffee.mean(axis=2, keepdims=True)
clipped = np.where(gray > 0.8 * 255, coffee * 0.7, coffee)
add("coffee_highlights_clipped", coffee, clipped)
add("coffee_noise", coffee, coffee + rng.normal(0, 4, coffee.shape))

out = []
for name, (a, b) in cases.items():
    io.imsave(f"{name}_a.png", a, check_contrast=False)
    io.imsave(f"{name}_b.png", b, check_contrast=False)
    fa, fb = a / 255.0, b / 255.0
    with np.errstate(divide="ignore"):
        p = peak_signal_noise_ratio(fa, fb, data_range=1.0)
    s7 = structural_similarity(fa, fb, channel_axis=2, data_range=1.0)
    row = {"name": name, "psnr": "inf" if np.isinf(p) else float(p), "ssim_uniform7": float(s7)}
    if min(a.shape[:2]) >= 11:
        row["ssim_gaussian11"] = float(structural_similarity(
            fa, fb, channel_axis=2, data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False))
    out.append(row)

with open("golden.json", "w") as f:
    json.dump({"skimage": skimage.__version__, "cases": out}, f, indent=1)
print(json.dumps(out, indent=1))
