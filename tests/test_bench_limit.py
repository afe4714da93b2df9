"""bench/bench_limit.py: its FLOP counter against hand computations, and one --quick run."""
import json
import math
import os
import subprocess
import sys

import pytest

from keras_dqn.presets import preset
from keras_dqn.q_network import build_q_network
from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "bench"))
import bench_limit  # noqa: E402

# The thesis CNN on 4x84x84, 'valid': 84 -> 20 (8x8/4) -> 9 (4x4/2) -> 7 (3x3/1), 7*7*64 = 3136
# into Dense 512, then 9 Q-values; 2 FLOPs per multiply-add.
THESIS_LAYERS = [2 * 20 * 20 * 8 * 8 * 4 * 32, 2 * 9 * 9 * 4 * 4 * 32 * 64,
                 2 * 7 * 7 * 3 * 3 * 64 * 64, 2 * 3136 * 512, 2 * 512 * 9]
# 'same' (atari100k): 84 -> 21 -> 11 -> 11, 11*11*64 = 7744; the dueling head 512 -> 9 + 1
# (advantage and value, in the model's layer order)
ATARI100K_LAYERS = [2 * 21 * 21 * 8 * 8 * 4 * 32, 2 * 11 * 11 * 4 * 4 * 32 * 64,
                    2 * 11 * 11 * 3 * 3 * 64 * 64, 2 * 7744 * 512, 2 * 512 * 9, 2 * 512 * 1]
CARTPOLE_LAYERS = [2 * 4 * 64, 2 * 64 * 64, 2 * 64 * 2]  # 4-64-64-2


def counted(name, shape, dtype, actions):
    model = build_q_network(shape, dtype, actions, preset(name))
    return [flops for _, flops in bench_limit.layer_flops(model)]


def test_the_counter_is_the_hand_count_of_the_thesis_cnn():
    assert counted("thesis", (4, 84, 84), "uint8", 9) == THESIS_LAYERS
    assert counted("atari100k", (4, 84, 84), "uint8", 9) == ATARI100K_LAYERS


def test_the_counter_is_the_hand_count_of_an_mlp():
    assert counted("cartpole", (4,), "float32", 2) == CARTPOLE_LAYERS


def test_train_steps_are_the_quoted_ones():
    # thesis: target on s', online forward and backward on s (4 forwards); atari100k's target
    # syncs every step, so it is the online net and Double DQN's pass on s' is that one pass
    thesis, passes = bench_limit.step_flops(sum(THESIS_LAYERS), preset("thesis"), False)
    assert (round(thesis / 1e9, 2), passes) == (2.39, 1)
    atari, passes = bench_limit.step_flops(sum(ATARI100K_LAYERS), preset("atari100k"), True)
    assert (round(atari / 1e9, 2), passes) == (4.10, 1)
    double, passes = bench_limit.step_flops(1, preset("atari100k"), False)
    assert (double, passes) == (32 * 5, 2)
    no_target = preset("thesis").replace(target_network=False)  # DeepMellow: online on s'
    assert bench_limit.step_flops(1, no_target, False) == (32 * 4, 1)


def quick(*args):
    return subprocess.run(
        [sys.executable, str(ROOT / "bench" / "bench_limit.py"), "--presets", "cartpole",
         "--quick", "--steps", "150", "--learn-start", "64", "--repeats", "2", "--calls", "3",
         "--json", *args], capture_output=True, text=True, cwd=ROOT, timeout=120)


@pytest.mark.parametrize("settings, layers", [
    ([], CARTPOLE_LAYERS),
    (["--set", "hidden_units=16,16"], [2 * 4 * 16, 2 * 16 * 16, 2 * 16 * 2]),  # step and loop
])
def test_a_quick_run_reports_positive_finite_fractions(settings, layers):
    done = quick(*settings)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["matmul_gflops"]["float32"] > 0 and result["presets"]["cartpole"]
    row = result["presets"]["cartpole"]
    assert "loop_error" not in row, row["loop_error"]
    assert row["step_gflop"] == pytest.approx(64 * sum(layers) * 5 / 1e9)
    assert row["loop_changes"].get("hidden_units") == ("16,16" if settings else None)
    for key in ("train_fraction", "loop_fraction", "loop_fraction_done", "steps_per_s"):
        assert row[key] > 0 and math.isfinite(row[key]), key


@pytest.mark.parametrize("onednn, presets, expected", [
    ("auto", ["cartpole", "thesis"], "1"),  # a CNN: oneDNN on x86, as cpu_kernels=auto
    ("auto", ["car_racing_fast"], "1"),  # a plug-in's CNN (its onednn_networks)
    ("auto", ["cartpole"], None),  # MLPs only: TensorFlow's own choice
    ("0", ["thesis"], "0"),
])
def test_the_train_steps_and_the_loops_get_the_kernels_a_run_gets(monkeypatch, onednn, presets,
                                                                  expected):
    monkeypatch.setenv("TF_ENABLE_ONEDNN_OPTS", "")  # recorded, so undone after the test
    monkeypatch.delenv("TF_ENABLE_ONEDNN_OPTS")
    monkeypatch.setattr("platform.machine", lambda: "x86_64")
    bench_limit.choose_kernels(onednn, presets)
    assert bench_limit.os.environ.get("TF_ENABLE_ONEDNN_OPTS") == expected


def test_both_benches_choose_the_kernels_before_tensorflow_is_imported():
    """TensorFlow reads TF_ENABLE_ONEDNN_OPTS once, at its import: a bench that imported it
    first measured Eigen where a run gets oneDNN (bench_learner.py did, until issue 40)."""
    code = ("import sys; sys.path[:0] = [sys.argv[1], sys.argv[1] + '/bench']\n"
            "import os, bench_learner, bench_limit\n"
            "bench_limit.choose_kernels('auto', ['thesis'])\n"
            "print('tensorflow' in sys.modules)\n"
            "os.environ.pop('TF_ENABLE_ONEDNN_OPTS', None)\n"
            "bench_learner.start_tensorflow('thesis CNN, float32')\n"
            "from keras_dqn.building import on_x86\n"
            "from keras_dqn.precision import cpu_kernels\n"
            "print(cpu_kernels(), 'onednn' if on_x86() else 'eigen')")
    env = {k: v for k, v in os.environ.items() if k != "TF_ENABLE_ONEDNN_OPTS"}
    done = subprocess.run([sys.executable, "-c", code, str(ROOT)], capture_output=True,
                          text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    imported, got, expected = done.stdout.split()[-3:]
    assert imported == "False" and got == expected


def test_a_bad_setting_is_one_line_before_anything_is_measured():
    done = quick("--set", "hidden_units=wide")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip() == "error: --set hidden_units=wide: expected tuple"
    kernels = quick("--set", "cpu_kernels=eigen")
    assert kernels.returncode == 2 and "give that instead" in kernels.stderr
