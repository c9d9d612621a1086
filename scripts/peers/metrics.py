"""scikit-image, the peer of spade-metrics: PSNR and SSIM on the frames the Rust bench wrote.

    python metrics.py DIR [REPS]     (writes DIR/metrics_python.json)
"""
import json
import sys
import time

import numpy as np
import skimage
from skimage.metrics import peak_signal_noise_ratio, structural_similarity


def timed(reps, f):
    value = f()
    ms = []
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        ms.append((time.perf_counter() - t0) * 1e3)
    ms.sort()
    return float(value), ms[len(ms) // 2]


def main():
    d = sys.argv[1]
    reps = int(sys.argv[2]) if len(sys.argv) > 2 else 20
    report = {"scikit_image_version": skimage.__version__}
    for n in [256, 512]:
        read = lambda what: np.fromfile(f"{d}/{what}_{n}.f32", dtype="<f4").reshape(n, n, 3).astype(np.float64)
        a, b = read("pred"), read("target")
        # SPADE's argument order is (pred, target); scikit-image's is (image_true, image_test).
        row = {}
        for name, f in [
            ("psnr", lambda: peak_signal_noise_ratio(b, a, data_range=1.0)),
            ("ssim_uniform7", lambda: structural_similarity(b, a, channel_axis=2, data_range=1.0)),
            ("ssim_gaussian11", lambda: structural_similarity(
                b, a, channel_axis=2, data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False)),
        ]:
            v, ms = timed(reps, f)
            row[name] = {"value": v, "ms": ms}
            print(f"scikit-image {name} {n}x{n}: {v:.8f} in {ms:.3f} ms (median of {reps})", file=sys.stderr)
        report[str(n)] = row
    json.dump(report, open(f"{d}/metrics_python.json", "w"), indent=2)


if __name__ == "__main__":
    main()
