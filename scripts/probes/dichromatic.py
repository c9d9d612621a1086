"""A dichromatic correction after the frame model, tried and not kept (twenty-fourth session).

Under the frame model's highlight map, each pixel is fitted in linear light as I = k d + s g: d the
surround's colour (a masked Gaussian of the pixels the map leaves out, sigma = short side / RATIO),
g the light's colour (the same average of I - d over the map's unsaturated pixels), k, s by least
squares; the correction is I - s g (the input's own detail kept, the light taken off), trusted by
the fit's residual and by how far d and g differ in colour; saturated pixels keep the model's
output (FILL=1: filled from the trusted corrections around them instead). TEX=T also distrusts a
surround whose colour varies more than T (textured surfaces).

Usage, on a split (paired against the model alone, per sequence, bootstrap 95% interval):
    python dichromatic.py eval DATA SPLIT MODEL.onnx 1,4,8 [RATIO]
and on one real frame (the model's output and map from spade-infer --mask-out):
    python dichromatic.py frame IN.png OUT_MODEL.png MAP.png OUT.png [RATIO]
"""
import os
import sys

import numpy as np

from common import pairs, read_png, run, session, write_png


def lin(a):
    return np.where(a <= 0.04045, a / 12.92, ((np.maximum(a, 0) + 0.055) / 1.055) ** 2.4)


def srgb(a):
    a = np.clip(a, 0, 1)
    return np.where(a <= 0.0031308, a * 12.92, 1.055 * a ** (1 / 2.4) - 0.055)


def blur(a, s):
    h, w = a.shape
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    return np.fft.irfft2(np.fft.rfft2(a) * np.exp(-2 * (np.pi * s) ** 2 * (fx * fx + fy * fy)), s=a.shape)


def mblur(v, w, s):
    den = np.maximum(blur(w, s), 1e-6)
    if v.ndim == 3:
        return np.stack([blur(v[..., c] * w, s) / den for c in range(v.shape[-1])], -1)
    return blur(v * w, s) / den


def refine(x, net, m, sigma):
    """sRGB input, model output and map -> the corrected sRGB output."""
    L, N = lin(x), lin(net)
    res_max = float(os.environ.get("RES", "0.15"))
    tex = float(os.environ.get("TEX", "1e9"))
    sat = L.max(-1) > 0.96
    w = ((m < 0.1) & (L.max(-1) < 0.8) & (L.sum(-1) > 0.01)).astype(np.float32)
    d = mblur(L, w, sigma)
    g = mblur(np.maximum(L - d, 0), (m * ((m > 0.3) & ~sat)).astype(np.float32), 2 * sigma)
    g = g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-6)
    dd, gg, dg = (d * d).sum(-1), (g * g).sum(-1), (d * g).sum(-1)
    di, gi = (d * L).sum(-1), (g * L).sum(-1)
    det = dd * gg - dg * dg
    k = (gg * di - dg * gi) / np.maximum(det, 1e-9)
    s = np.clip((dd * gi - dg * di) / np.maximum(det, 1e-9), 0, None)
    D = np.clip(L - s[..., None] * g, 0, None)
    res = np.linalg.norm(L - k[..., None] * d - s[..., None] * g, axis=-1) / np.maximum(np.linalg.norm(L, axis=-1), 1e-6)
    cos = dg / np.maximum(np.sqrt(dd * gg), 1e-9)
    cv = np.sqrt(np.maximum(mblur(L * L, w, sigma) - d * d, 0).sum(-1)) / np.maximum(np.linalg.norm(d, axis=-1), 1e-6)
    t = np.clip((tex - cv) / (tex * 0.5), 0, 1)
    c = np.clip((0.98 - cos) / 0.1, 0, 1) * np.clip((res_max - res) / (res_max * 0.66), 0, 1) * ~sat * (det > 1e-6) * t
    a = (np.clip(m, 0, 1) * c)[..., None]
    out = (1 - a) * N + a * D
    if os.environ.get("FILL", "0") == "1":
        wv = (c * (m > 0.2)).astype(np.float32)
        fill = mblur(D, wv, sigma / 2)
        support = blur(wv, sigma / 2) / np.maximum(blur(np.ones_like(wv), sigma / 2), 1e-6)
        af = (np.clip(m, 0, 1) * sat * np.clip(support / 0.05, 0, 1) * t)[..., None]
        out = (1 - af) * out + af * fill
    return srgb(out)


def psnr(a, b):
    return 10 * np.log10(1 / max(float(np.mean((np.clip(a, 0, 1) - b) ** 2)), 1e-12))


def main():
    mode = sys.argv[1]
    if mode == "frame":
        x_path, net_path, map_path, out_path = sys.argv[2:6]
        ratio = float(sys.argv[6]) if len(sys.argv) > 6 else 54
        w, h = map(int, os.popen(f"ffprobe -v error -show_entries stream=width,height -of csv=p=0 {x_path}").read().strip().split(","))
        x, net, m = read_png(x_path, w, h), read_png(net_path, w, h), read_png(map_path, w, h)[..., 0]
        write_png(out_path, refine(x, net, m, min(w, h) / ratio))
        return
    data, split, model, frames = sys.argv[2:6]
    ratio = float(sys.argv[6]) if len(sys.argv) > 6 else 54
    sess = session(model)
    per = {}
    for q, f, x, t in pairs(data, split, [int(v) for v in frames.split(",")]):
        d, h = run(sess, x)
        d = np.clip(d, 0, 1)
        r = refine(x, d, h, min(x.shape[:2]) / ratio)
        per.setdefault((q["id"], q["material"], q.get("scene", "")), []).append((psnr(x, t), psnr(d, t), psnr(r, t)))
    rows = np.array([np.mean(v, 0) for v in per.values()])
    diff = rows[:, 2] - rows[:, 1]
    rng = np.random.default_rng(0)
    boot = [rng.choice(diff, len(diff)).mean() for _ in range(2000)]
    print(f"{data} {split} ({len(rows)} sequences): input {rows[:, 0].mean():.2f} dB, model {rows[:, 1].mean():.2f}, "
          f"corrected {rows[:, 2].mean():.2f}; corrected - model {diff.mean():+.3f} [{np.percentile(boot, 2.5):+.3f}, {np.percentile(boot, 97.5):+.3f}]")
    for key, v in zip(per, rows):
        print(" ", *key, " ".join(f"{z:.2f}" for z in v))


if __name__ == "__main__":
    main()
