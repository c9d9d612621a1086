"""What the probes share: PNGs in and out through ffmpeg, a dataset split's frame pairs, one run
of a SPADE ONNX model."""
import json
import subprocess

import numpy as np
import onnxruntime as ort

LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)


def read_png(path, w, h, vf=None):
    """An image as float32 RGB [h, w, 3] in [0, 1]; `vf` an ffmpeg filter (e.g. an area scale to w x h)."""
    cmd = ["ffmpeg", "-loglevel", "error", "-i", path] + (["-vf", vf] if vf else []) + ["-f", "rawvideo", "-pix_fmt", "rgb24", "-"]
    raw = subprocess.run(cmd, capture_output=True, check=True).stdout
    return np.frombuffer(raw, np.uint8).reshape(h, w, 3).astype(np.float32) / 255


def write_png(path, img):
    """Float RGB [h, w, 3] in [0, 1] to a PNG."""
    h, w = img.shape[:2]
    subprocess.run(["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-i", "-", path],
                   input=(np.clip(img, 0, 1) * 255).round().astype(np.uint8).tobytes(), check=True)


def pairs(data, split, frames, sequences=None):
    """(sequence record, frame number, input, target) for the frames of a split's sequences (the
    first `sequences` of them, or all)."""
    seqs = [q for q in json.load(open(f"{data}/manifest.json"))["sequences"] if q["split"] == split]
    for q in seqs[:sequences]:
        w, h = q["width"], q["height"]
        for f in frames:
            yield (q, f, read_png(f"{data}/{q['path']}/specular/{f:04d}.png", w, h),
                   read_png(f"{data}/{q['path']}/diffuse/{f:04d}.png", w, h))


def session(model):
    return ort.InferenceSession(model, providers=["CPUExecutionProvider"])


def run(sess, x):
    """One frame through a frame model: its diffuse output [h, w, 3] (not clipped) and map [h, w]."""
    d, h = sess.run(None, {sess.get_inputs()[0].name: x.transpose(2, 0, 1)[None].copy()})
    return d[0].transpose(1, 2, 0), h[0, 0]
