"""Python onnxruntime, the peer of spade-infer's session: same ONNX file, same input, same threads.

    python ort_session.py DIR      (reads DIR/ort_rust.json and the raw inputs; writes DIR/ort_python.json)
"""
import json
import sys
import time

import numpy as np
import onnxruntime as ort


def main():
    d = sys.argv[1]
    rows = json.load(open(f"{d}/ort_rust.json"))
    out = []
    for r in rows:
        tag = f"{r['model']}_{r['size']}"
        x = np.fromfile(f"{d}/{tag}.in.f32", dtype="<f4").reshape(r["shape"])
        want = np.fromfile(f"{d}/{tag}.out.f32", dtype="<f4").reshape(x.shape[:-3] + (3,) + x.shape[-2:])
        so = ort.SessionOptions()
        so.intra_op_num_threads = r["threads"]
        t0 = time.perf_counter()
        s = ort.InferenceSession(r["file"], so, providers=["CPUExecutionProvider"])
        load_ms = (time.perf_counter() - t0) * 1e3
        got = s.run(["diffuse"], {"specular": x})[0]
        diff = float(np.abs(got - want).max())
        ms = []
        for _ in range(r["reps"]):
            t0 = time.perf_counter()
            s.run(["diffuse"], {"specular": x})
            ms.append((time.perf_counter() - t0) * 1e3)
        ms.sort()
        # What ONNX Runtime's graph optimisation buys on this model (both sides use the default, ALL).
        levels = {}
        for lname, level in [("disabled", ort.GraphOptimizationLevel.ORT_DISABLE_ALL),
                             ("basic", ort.GraphOptimizationLevel.ORT_ENABLE_BASIC),
                             ("extended", ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED),
                             ("all", ort.GraphOptimizationLevel.ORT_ENABLE_ALL)]:
            so2 = ort.SessionOptions()
            so2.intra_op_num_threads = r["threads"]
            so2.graph_optimization_level = level
            s2 = ort.InferenceSession(r["file"], so2, providers=["CPUExecutionProvider"])
            s2.run(["diffuse"], {"specular": x})
            t = []
            for _ in range(max(3, r["reps"] // 2)):
                t0 = time.perf_counter()
                s2.run(["diffuse"], {"specular": x})
                t.append((time.perf_counter() - t0) * 1e3)
            t.sort()
            levels[lname] = t[len(t) // 2]
        out.append({**r, "ms_median": ms[len(ms) // 2], "ms_min": ms[0], "load_ms": load_ms,
                    "max_abs_diff_vs_rust": diff, "onnxruntime_version": ort.__version__,
                    "graph_optimisation_ms": levels})
        print(f"python onnxruntime session {tag}: {ms[len(ms) // 2]:.1f} ms per call; output vs spade-infer {diff:.2e}", file=sys.stderr)
    json.dump(out, open(f"{d}/ort_python.json", "w"), indent=2)


if __name__ == "__main__":
    main()
