"""Would the surface colour around a highlight, painted over it, beat the network? A probe for
docs/realworld.md (twenty-second session), not a shipped method. For each frame of a split: the
model's output d and map h; the surround colour mu = normalised Gaussian convolution (sigma =
S x the short side) of d over the pixels the map leaves (h < 0.1) and the input does not clip;
its spread var (summed channel variance); out = (1 - a) d + a mu with a = clamp((h - 0.1) / 0.4)
x exp(-var / T^2) (only where the surround is uniform). PSNR against the target, per frame.

  python surround_fill.py MODEL.onnx DATA SPLIT FRAMES   (FRAMES: 1,5; needs numpy, onnxruntime
  and ffmpeg: $HOME/.cache/spade/pypeers from scripts/bootstrap.sh peers)
"""
import sys

import numpy as np

from common import pairs, run, session


def blur(a, s):
    """Gaussian blur by FFT, zero padding of 3 sigma."""
    r = int(3 * s) + 1
    hh, ww = a.shape[:2]
    p = np.pad(a, [(r, r), (r, r)] + [(0, 0)] * (a.ndim - 2))
    fy = np.fft.fftfreq(p.shape[0])
    fx = np.fft.rfftfreq(p.shape[1])
    g = np.exp(-2 * (np.pi * s) ** 2 * (fy[:, None] ** 2 + fx[None, :] ** 2))
    if a.ndim == 3:
        g = g[..., None]
    o = np.fft.irfft2(np.fft.rfft2(p, axes=(0, 1)) * g, s=p.shape[:2], axes=(0, 1))
    return o[r:r + hh, r:r + ww].astype(np.float32)


def surround_fill(x, d, h, sigma, tau, lo=0.1, hi=0.5):
    ring = ((h[..., 0] < lo) & (x.max(2) < 0.98)).astype(np.float32)
    m0 = blur(ring, sigma)[..., None]
    m1 = blur(ring[..., None] * d, sigma)
    m2 = blur(ring[..., None] * d * d, sigma)
    mu = m1 / np.maximum(m0, 1e-6)
    var = np.maximum(m2 / np.maximum(m0, 1e-6) - mu * mu, 0).sum(2, keepdims=True)
    a = np.clip((h - lo) / (hi - lo), 0, 1) * np.exp(-var / (tau * tau)) * (m0 > 0.05)
    return (1 - a) * d + a * mu


def psnr(a, b):
    return -10 * np.log10(np.mean((np.clip(a, 0, 1) - b) ** 2) + 1e-12)


def main():
    model, data, split = sys.argv[1], sys.argv[2], sys.argv[3]
    frames = [int(f) for f in sys.argv[4].split(",")]
    configs = [(s, t) for s in (1 / 32, 1 / 16) for t in (0.02, 0.05, 0.1)]
    sess = session(model)
    rows = []
    for q, _, x, t in pairs(data, split, frames):
        d, h = run(sess, x)
        d = np.clip(d, 0, 1)
        h = h[..., None]
        side = min(q["width"], q["height"])
        rows.append([psnr(x, t), psnr(d, t)] + [psnr(surround_fill(x, d, h, s * side, tau), t) for s, tau in configs])
    a = np.array(rows)
    print(f"{data} {split}: {len(rows)} frames; PSNR dB, and against the model (mean, worst, best frame)")
    for i, n in enumerate(["input", "model"] + [f"fill sigma {s:.3f} x side, T {t}" for s, t in configs]):
        dl = a[:, i] - a[:, 1]
        print(f"{n:32s} {a[:, i].mean():7.3f}  {dl.mean():+.3f} ({dl.min():+.2f}, {dl.max():+.2f})")


main()
