"""The Python pipeline a user would write instead of spade-infer: imageio-ffmpeg + numpy +
onnxruntime. Decodes a video, runs the model (the frame model one frame per call; the temporal
model on consecutive windows of WINDOW frames, no overlap), encodes H.264 with the same settings
spade-infer uses by default (libx264, preset veryfast, CRF 18, yuv420p). Prints one JSON line with timings.

    python ort_pipeline.py INPUT OUTPUT MODEL THREADS [WINDOW]
"""
import json
import sys
import time

import imageio_ffmpeg
import numpy as np
import onnxruntime as ort


def main():
    t_start = time.perf_counter()
    src, dst, model, threads = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    window = int(sys.argv[5]) if len(sys.argv) > 5 else 8
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    sess = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
    temporal = len(sess.get_inputs()[0].shape) == 5
    reader = imageio_ffmpeg.read_frames(src)
    meta = next(reader)
    w, h = meta["size"]
    writer = imageio_ffmpeg.write_frames(
        dst, (w, h), fps=meta["fps"], codec="libx264", pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
        quality=None, macro_block_size=1, output_params=["-preset", "veryfast", "-crf", "18"])
    writer.send(None)
    model_s, frames = 0.0, 0

    def run(batch):
        nonlocal model_s, frames
        x = np.stack(batch).astype(np.float32) / 255.0          # [T, H, W, 3]
        x = np.ascontiguousarray(x.transpose(0, 3, 1, 2))          # [T, 3, H, W]
        if temporal:
            x = x[None]
        t0 = time.perf_counter()
        y = sess.run(["diffuse"], {"specular": x})[0]
        model_s += time.perf_counter() - t0
        y = y.reshape(-1, 3, h, w).transpose(0, 2, 3, 1)
        for f in np.clip(np.rint(y * 255.0), 0, 255).astype(np.uint8):
            writer.send(np.ascontiguousarray(f).tobytes())
            frames += 1

    pending = []
    for raw in reader:
        pending.append(np.frombuffer(raw, dtype=np.uint8).reshape(h, w, 3))
        if len(pending) == (window if temporal else 1):
            run(pending)
            pending = []
    if pending:
        run(pending)
    writer.close()
    total = time.perf_counter() - t_start
    print(json.dumps({"frames": frames, "total_s": total, "model_s": model_s,
                      "ms_per_frame": 1e3 * total / frames, "model_ms_per_frame": 1e3 * model_s / frames}))


if __name__ == "__main__":
    main()
