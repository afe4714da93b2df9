#!/usr/bin/env bash
# The learner on a GPU: the same code with a GPU build of TensorFlow. Uses the Python given in
# $PYTHON (default python3) if its TensorFlow sees a GPU; otherwise tries to install
# tensorflow[and-cuda] into bench/.gpu-venv (which needs the package index: a machine without
# one must bring the wheels, e.g. `pip download "tensorflow[and-cuda]"` beforehand and
# PIP_FIND_LINKS=DIR PIP_NO_INDEX=1). Then it says which GPU TensorFlow sees and what
# precision=auto picks there, and prints the atari100k train step's time (bench_learner.py,
# its atari100k variants, one round) and the Ms. Pac-Man loop's steps/s (bench_atari.py, ours
# only). The NumPy actor and the learner thread are CPU-only: on a GPU the agent acts through
# TensorFlow and trains in the loop. Then the test suite's learner part on that TensorFlow,
# and the atari100k loop's agent steps/s over $STEPS steps (default 3000, learning from step
# 1,600 as the preset does). Each step has a timeout; about 8 minutes without the install.
# From the repository root:
#
#     bash bench/gpu_check.sh
#     GPU_CHECK_ON_CPU=1 STEPS=300 bash bench/gpu_check.sh    # the same steps on a CPU (a dry run)
#
# The dry run's tests take the code's GPU branches (bench/fake_gpu.py: TensorFlow says it sees
# a GPU while the ops run on the CPU), so a test that assumes a CPU fails there, not on the GPU.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
sees_gpu() { "$1" -c "import tensorflow as tf, sys; sys.exit(not tf.config.list_physical_devices('GPU'))" 2>/dev/null; }
STEPS=${STEPS:-3000}
if [ -n "${GPU_CHECK_ON_CPU:-}" ]; then
    echo "GPU_CHECK_ON_CPU: the steps on this machine's TensorFlow, GPU or not"
elif ! sees_gpu "$PY"; then
    VENV=bench/.gpu-venv
    if [ ! -x "$VENV/bin/python" ]; then
        python3 -m venv "$VENV"
        # the README's GPU install: tensorflow[and-cuda] beside tensorflow-cpu, pip putting it last
        timeout 1800 "$VENV/bin/pip" install -q --disable-pip-version-check -e ".[test,gpu]" || {
            echo "could not install tensorflow[and-cuda] (no package index here? see above)" >&2
            exit 1; }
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
LEARNER=(--rounds 1 --only atari100k)
if [ -n "${GPU_CHECK_ON_CPU:-}" ]; then
    LEARNER+=(--train-only)  # on a CPU the batch-1 TF forward bench_learner times is minutes
fi
timeout 300 "$PY" bench/bench_learner.py "${LEARNER[@]}"
timeout 300 "$PY" bench/bench_atari.py --steps "$STEPS" --repeats 1 --no-sb3 \
    --variants "ours, float32;ours, precision=auto"
TESTS=(-m pytest -q -n 0 -p no:cacheprovider tests/test_dqn.py tests/test_batch.py
       tests/test_network.py tests/test_learner.py)
if [ -n "${GPU_CHECK_ON_CPU:-}" ]; then
    PYTHONPATH="$PWD/bench${PYTHONPATH:+:$PYTHONPATH}" timeout 600 "$PY" "${TESTS[@]}" -p fake_gpu
else
    timeout 600 "$PY" "${TESTS[@]}"
fi
RUN=$(mktemp -d)
timeout 900 "$PY" main.py --config atari100k --steps "$STEPS" --seed 0 --json --run-dir "$RUN/run" \
    --set learn_start=$(( STEPS < 1600 ? STEPS / 2 : 1600 )) eval_every=0 plot_every=0 \
    tensorboard=0 final_eval_episodes=0 save_replay=0 | tail -1 > "$RUN/summary.json"
"$PY" -c "
import json, sys
s = json.load(open(sys.argv[1]))
print(f'atari100k loop: {s[\"steps\"]} agent steps in {s[\"loop_seconds\"]:.1f} s: '
      f'{s[\"steps\"] / s[\"loop_seconds\"]:.1f} agent steps/s, {s[\"training_count\"]} gradient steps; '
      f'100k steps would take {100_000 / (s[\"steps\"] / s[\"loop_seconds\"]) / 60:.0f} min')" "$RUN/summary.json"
rm -rf "$RUN"
