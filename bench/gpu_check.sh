#!/usr/bin/env bash
# The learner on a GPU: the same code with the GPU build of TensorFlow. Installs it beside the
# project (tensorflow[and-cuda] replaces tensorflow-cpu in a venv of its own), says which GPU
# TensorFlow sees and what precision=auto picks there, then prints the train step and acting
# times (bench_learner.py, one round) and the Ms. Pac-Man loop's steps/s (bench_atari.py,
# ours only). About 10 minutes with the install; run from the repository root:
#
#     bash bench/gpu_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${GPU_VENV:-bench/.gpu-venv}
if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install -q --disable-pip-version-check -e ".[test]"
    "$VENV/bin/pip" uninstall -q -y tensorflow-cpu
    "$VENV/bin/pip" install -q --disable-pip-version-check "tensorflow[and-cuda]"
fi
PY="$VENV/bin/python"
nvidia-smi --query-gpu=name,memory.total,compute_cap --format=csv || true
"$PY" - <<'PYTHON'
import sys; sys.path.insert(0, ".")
import tensorflow as tf
from network import compute_precision
gpus = tf.config.list_physical_devices("GPU")
print("TensorFlow", tf.__version__, "GPUs:", gpus)
if not gpus:
    sys.exit("no GPU visible to TensorFlow: the check would time the CPU")
print("precision=auto ->", compute_precision("auto"))
PYTHON
"$PY" bench/bench_learner.py --rounds 1
"$PY" bench/bench_atari.py --steps 3000 --repeats 1 --no-sb3
