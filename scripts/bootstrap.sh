#!/usr/bin/env bash
# SPADE bootstrap: installs what the tools need, pinned and checked, idempotent.
#   scripts/bootstrap.sh infer   ffmpeg + ONNX Runtime 1.31.1 + OpenVINO 2026.4.1's CPU runtime (spade-infer)
#   scripts/bootstrap.sh full    infer + Blender 3.4, libtorch 2.13.0 (for tch 0.26), fonts
#   scripts/bootstrap.sh peers   full + a Python venv with the tools users would pick instead
#                                (scikit-image, onnxruntime, imageio-ffmpeg, PyTorch) for make bench-peers
# Everything that is not a Debian package goes under ${SPADE_DEPS:-$HOME/.cache/spade};
# the repo gets a `.deps` symlink to it so that cargo (see .cargo/config.toml) finds libtorch
# without anyone exporting variables.
set -euo pipefail

TIER="${1:-infer}"
case "$TIER" in infer|full|peers) ;; *) echo "usage: $0 infer|full|peers" >&2; exit 2;; esac

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEPS="${SPADE_DEPS:-$HOME/.cache/spade}"
WHEELS="$DEPS/wheels"
mkdir -p "$WHEELS"

ORT_VERSION=1.31.1
ORT_WHEEL="onnxruntime-${ORT_VERSION}-cp311-cp311-manylinux_2_28_x86_64.whl"
ORT_SHA=5752bd508126ae7c49894d3b9d2e83f0c3d487319246d04c444b393308d7ad7f
OV_VERSION=2026.4.1
OV_WHEEL="openvino-${OV_VERSION}-22982-cp311-cp311-manylinux_2_28_x86_64.whl"
OV_SHA=2d22b1da03f7caf74df30e9f6417d0ab2f637e4a38e08e1dcd294d2c37407aaf
TORCH_VERSION=2.13.0
TORCH_WHEEL="torch-${TORCH_VERSION}-cp311-cp311-manylinux_2_28_x86_64.whl"
TORCH_SHA=60fcdcb2f3876e21146cb4524ef06397d727ca9ad5f020818547e25075fe3cb7
CUDART_WHEEL="nvidia_cuda_runtime-13.0.96-py3-none-manylinux2014_x86_64.manylinux_2_17_x86_64.whl"
CUDART_SHA=7f82250d7782aa23b6cfe765ecc7db554bd3c2870c43f3d1821f1d18aebf0548
CUPTI_WHEEL="nvidia_cuda_cupti-13.0.85-py3-none-manylinux_2_25_x86_64.whl"
CUPTI_SHA=4eb01c08e859bf924d222250d2e8f8b8ff6d3db4721288cf35d14252a4d933c8

log() { echo "bootstrap: $*" >&2; }
PY="$(command -v python3 || true)"
[ -n "$PY" ] || { log "python3 is needed to fetch wheels from PyPI"; exit 1; }

apt_install() {
  local missing=()
  for p in "$@"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
  [ ${#missing[@]} -eq 0 ] && return 0
  log "installing Debian packages: ${missing[*]}"
  local SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -q >/dev/null
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null
}

# fetch WHEEL SHA SPEC: download a pinned wheel into $WHEELS and verify its sha256.
fetch() {
  local wheel="$1" sha="$2" spec="$3"
  if [ ! -f "$WHEELS/$wheel" ] || ! echo "$sha  $WHEELS/$wheel" | sha256sum -c --status; then
    log "downloading $spec"
    rm -f "$WHEELS/$wheel"
    PIP_ROOT_USER_ACTION=ignore "$PY" -m pip download -q --disable-pip-version-check --no-deps --only-binary=:all: --platform manylinux_2_28_x86_64 \
      --platform manylinux_2_25_x86_64 --platform manylinux2014_x86_64 --python-version 3.11 \
      "$spec" -d "$WHEELS"
  fi
  echo "$sha  $WHEELS/$wheel" | sha256sum -c --status || {
    log "sha256 mismatch for $WHEELS/$wheel (expected $sha)"; exit 1; }
}

# --- infer tier -------------------------------------------------------------------------------
apt_install ffmpeg

ORT_DIR="$DEPS/onnxruntime-$ORT_VERSION"
if [ ! -f "$ORT_DIR/.ok" ]; then
  fetch "$ORT_WHEEL" "$ORT_SHA" "onnxruntime==$ORT_VERSION"
  mkdir -p "$ORT_DIR"
  "$PY" - "$WHEELS/$ORT_WHEEL" "$ORT_DIR" <<'PYEOF'
import sys, zipfile, os
whl, out = sys.argv[1], sys.argv[2]
name = "onnxruntime/capi/libonnxruntime.so.1.31.1"
with zipfile.ZipFile(whl) as z, open(os.path.join(out, "libonnxruntime.so.1.31.1.part"), "wb") as f:
    f.write(z.read(name))
os.replace(os.path.join(out, "libonnxruntime.so.1.31.1.part"), os.path.join(out, "libonnxruntime.so.1.31.1"))
PYEOF
  touch "$ORT_DIR/.ok"
fi

# OpenVINO's C API, core, CPU plugin and ONNX reader (spade-infer --backend openvino); ~92 MB of
# the 59 MB wheel's 210 MB: the GPU/NPU plugins and the other frontends stay out.
OV_DIR="$DEPS/openvino-$OV_VERSION"
if [ ! -f "$OV_DIR/.ok" ]; then
  fetch "$OV_WHEEL" "$OV_SHA" "openvino==$OV_VERSION"
  rm -rf "$OV_DIR.part"
  mkdir -p "$OV_DIR.part/lib"
  "$PY" - "$WHEELS/$OV_WHEEL" "$OV_DIR.part/lib" <<'PYEOF'
import sys, zipfile, os
whl, out = sys.argv[1], sys.argv[2]
keep = ["libopenvino.so.2641", "libopenvino_c.so.2641", "libopenvino_intel_cpu_plugin.so",
        "libopenvino_onnx_frontend.so.2641", "libtbb.so.12", "libtbbbind_2_5.so.3",
        "libtbbmalloc.so.2", "libhwloc.so.15"]
with zipfile.ZipFile(whl) as z:
    for name in keep:
        with open(os.path.join(out, name), "wb") as f:
            f.write(z.read("openvino/libs/" + name))
    with open(os.path.join(out, "..", "LICENSE"), "wb") as f:
        f.write(z.read("openvino-2026.4.1.dist-info/licenses/LICENSE"))
PYEOF
  rm -rf "$OV_DIR"
  mv "$OV_DIR.part" "$OV_DIR"
  touch "$OV_DIR/.ok"
fi

ln -sfn "$DEPS" "$REPO/.deps"

if [ "$TIER" = infer ]; then
  log "infer tier ready: ffmpeg $(ffmpeg -version | head -1 | cut -d' ' -f3), ONNX Runtime $ORT_VERSION in $ORT_DIR, OpenVINO $OV_VERSION in $OV_DIR"
  exit 0
fi

# --- full tier --------------------------------------------------------------------------------
apt_install blender python3-numpy libegl1 libegl-mesa0 libgl1-mesa-dri fonts-dejavu-core
# SPADE-2's texture pools: photographs (GPL-2+) and more fonts for generated print.
apt_install mate-backgrounds fonts-liberation2 fonts-freefont-ttf

TORCH_DIR="$DEPS/libtorch-$TORCH_VERSION"
if [ ! -f "$TORCH_DIR/.ok" ]; then
  fetch "$TORCH_WHEEL" "$TORCH_SHA" "torch==$TORCH_VERSION"
  fetch "$CUDART_WHEEL" "$CUDART_SHA" "nvidia-cuda-runtime==13.0.96"
  fetch "$CUPTI_WHEEL" "$CUPTI_SHA" "nvidia-cuda-cupti==13.0.85"
  log "unpacking libtorch $TORCH_VERSION into $TORCH_DIR"
  rm -rf "$TORCH_DIR.part"
  PIP_ROOT_USER_ACTION=ignore "$PY" -m pip install -q --disable-pip-version-check --no-deps --no-index --target "$TORCH_DIR.part" \
    "$WHEELS/$TORCH_WHEEL" "$WHEELS/$CUDART_WHEEL" "$WHEELS/$CUPTI_WHEEL"
  # CUDA-only and Python-only parts that a CPU build of tch never loads.
  ( cd "$TORCH_DIR.part/torch/lib" && rm -f libtorch_cuda.so libtorch_cuda_linalg.so libc10_cuda.so \
      libtorch_nvshmem.so libcaffe2_nvrtc.so libtorch_python.so )
  rm -rf "$TORCH_DIR.part/torchgen" "$TORCH_DIR.part/functorch" "$TORCH_DIR.part/torch/bin"
  rm -rf "$TORCH_DIR"
  mv "$TORCH_DIR.part" "$TORCH_DIR"
  touch "$TORCH_DIR/.ok"
fi
# One stable name for .cargo/config.toml.
ln -sfn "$TORCH_DIR/torch" "$DEPS/libtorch"

# The ONNX reference checker (onnx.checker, full_check) for the export tests; Python only here.
ONNX_PY="$DEPS/pyonnx"
if [ ! -f "$ONNX_PY/.ok" ]; then
  log "creating $ONNX_PY with onnx==1.23.0 (export tests run onnx.checker)"
  rm -rf "$ONNX_PY"
  "$PY" -m venv "$ONNX_PY"
  PIP_ROOT_USER_ACTION=ignore "$ONNX_PY/bin/pip" install -q --disable-pip-version-check onnx==1.23.0
  touch "$ONNX_PY/.ok"
fi

log "full tier ready: Blender $(blender --version 2>/dev/null | head -1 | cut -d' ' -f2), libtorch $TORCH_VERSION in $TORCH_DIR"

[ "$TIER" = peers ] || exit 0
# The peers for make bench-peers: what a user would run instead of SPADE, pinned. PyTorch is the
# same 2.13.0 wheel libtorch came from, installed whole (with its CUDA wheels, ~4.7 GB) because
# Python torch will not import without them; only the benchmarks use it.
PEERS_PY="$DEPS/pypeers"
PEERS_SPEC="numpy==2.4.6 scikit-image==0.26.0 imageio-ffmpeg==0.8.2 safetensors==0.8.0 $ORT_WHEEL $TORCH_WHEEL"
if [ "$(cat "$PEERS_PY/.ok" 2>/dev/null)" != "$PEERS_SPEC" ]; then
  log "setting up $PEERS_PY ($PEERS_SPEC; a few GB the first time)"
  [ -x "$PEERS_PY/bin/pip" ] || "$PY" -m venv "$PEERS_PY"
  PIP_ROOT_USER_ACTION=ignore "$PEERS_PY/bin/pip" install -q --disable-pip-version-check \
    numpy==2.4.6 scikit-image==0.26.0 imageio-ffmpeg==0.8.2 safetensors==0.8.0 "$WHEELS/$ORT_WHEEL" "$WHEELS/$TORCH_WHEEL"
  echo "$PEERS_SPEC" > "$PEERS_PY/.ok"
fi
log "peers ready in $PEERS_PY: $("$PEERS_PY/bin/python" -c 'import torch, onnxruntime, skimage; print("torch", torch.__version__, "onnxruntime", onnxruntime.__version__, "scikit-image", skimage.__version__)')"
