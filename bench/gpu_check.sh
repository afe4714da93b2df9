#!/usr/bin/env bash
# The learner on a GPU: the same code with a GPU build of TensorFlow. Uses the Python given in
# $PYTHON (default python3) if its TensorFlow sees a GPU; otherwise tries to install
# tensorflow[and-cuda] into bench/.gpu-venv (which needs the package index: a machine without
# one must bring the wheels, e.g. `pip download "tensorflow[and-cuda]"` beforehand and
# PIP_FIND_LINKS=DIR PIP_NO_INDEX=1). Then it says which GPU TensorFlow sees and what
# precision=auto picks there, and prints the train step and acting times (bench_learner.py,
# one round) and the Ms. Pac-Man loop's steps/s (bench_atari.py, ours only). The NumPy actor
# and the learner thread are CPU-only: on a GPU the agent acts through TensorFlow.
# Each step has a timeout; about 5 minutes without the install. From the repository root:
#
#     bash bench/gpu_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
sees_gpu() { "$1" -c "import tensorflow as tf, sys; sys.exit(not tf.config.list_physical_devices('GPU'))" 2>/dev/null; }
if ! sees_gpu "$PY"; then
    VENV=bench/.gpu-venv
    if [ ! -x "$VENV/bin/python" ]; then
        python3 -m venv "$VENV"
        # the README's GPU install: tensorflow[and-cuda] beside tensorflow-cpu, pip putting it last
        timeout 1800 "$VENV/bin/pip" install -q --disable-pip-version-check -e ".[test,gpu]"
    fi
    PY="$VENV/bin/python"
    sees_gpu "$PY" || { echo "no GPU visible to TensorFlow: nothing to check" >&2; exit 1; }
fi
nvidia-smi --query-gpu=name,memory.total,compute_cap --format=csv || true
timeout 120 "$PY" -c "
import sys; sys.path.insert(0, '.')
import tensorflow as tf
from keras_dqn.precision import compute_precision
print('TensorFlow', tf.__version__, tf.config.list_physical_devices('GPU'))
print('precision=auto ->', compute_precision('auto'))"
timeout 300 "$PY" bench/bench_learner.py --rounds 1
timeout 300 "$PY" bench/bench_atari.py --steps 3000 --repeats 1 --no-sb3 \
    --variants "ours, float32;ours, precision=auto"
