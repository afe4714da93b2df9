"""Resuming (resume.py): an env's state carried to another env, and a run stopped inside an
evaluation and resumed that equals the uninterrupted run, checkpoint and log alike."""
import signal
import subprocess
import sys

import numpy as np
import pytest

from keras_dqn import checkpoint
from keras_dqn import environment
from keras_dqn import plotting
from keras_dqn import resume
from keras_dqn.presets import preset
from tests.conftest import ROOT, run_main, started


@pytest.mark.parametrize("name", ["cartpole", "thesis"])
def test_an_env_snapshot_restored_elsewhere_plays_on_identically(name):
    config = preset(name)
    env, _ = environment.make_gym_env(config)
    env.reset(seed=5)
    for i in range(10):
        env.step(i % 2)
    values, arrays = resume.snapshot_env(env)
    actions = [i % 2 for i in range(20)]  # CartPole stays up under these: no terminal
    expected = [env.step(a)[:4] for a in actions]
    other, _ = environment.make_gym_env(config)
    other.reset(seed=99)
    assert resume.restore_env(other, values, arrays)
    for want, got in zip(expected, (other.step(a)[:4] for a in actions)):
        assert np.array_equal(want[0], got[0]) and want[1:] == got[1:]
    # an env built differently (no watchdog / no time limit) is left alone: a new game
    different, _ = environment.make_gym_env(config.replace(watchdog_steps=0) if name == "thesis"
                                        else config.replace(env_id="MountainCar-v0"))
    different.reset(seed=1)
    assert not resume.restore_env(different, values, arrays)


# 3,000 steps with an evaluation at step 1,000 that plays 20,000 frames (a few seconds)
RESUMABLE = ["--set", "tensorboard=0", "deterministic=1", "plot_every=0", "learn_start=200",
             "max_steps=3000", "final_eval_episodes=0", "eval_every=1000", "eval_episodes=none",
             "eval_frames=20000"]


def log_without_times(run_dir):
    return [{k: v for k, v in row.items() if k != "wall_time"}
            for row in plotting.read_log(run_dir / "log.csv")]


def test_stopped_inside_an_evaluation_and_resumed_equals_uninterrupted(tmp_path):
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    # the uninterrupted run beside the one to stop: independent, and equal under op determinism
    with started(["--config", "cartpole", "--seed", "0", "--run-dir", whole, *RESUMABLE],
                 tmp_path / "whole.err") as uninterrupted:
        process = subprocess.Popen(
            [sys.executable, str(ROOT / "main.py"), "--config", "cartpole", "--seed", "0",
             "--run-dir", str(parts), *RESUMABLE], stdout=subprocess.PIPE, text=True)
        for line in process.stdout:
            if line.startswith("Evaluating at step"):
                break
        process.send_signal(signal.SIGINT)
        process.communicate(timeout=60)
        assert process.returncode == 0
        assert uninterrupted.wait(timeout=300) == 0, (tmp_path / "whole.err").read_text()[-2000:]
    meta, _ = checkpoint.inspect(parts / "checkpoint.h5")
    assert meta["eval_pending"] and meta["step_count"] < 3000  # stopped inside the evaluation
    assert "meta/step_count" in checkpoint.differences(whole / "checkpoint.h5",
                                                       parts / "checkpoint.h5")
    resumed = run_main("--load", parts / "checkpoint.h5", "--set", "deterministic=1",
                       timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resumed the game in progress" in resumed.stdout
    assert checkpoint.differences(whole / "checkpoint.h5", parts / "checkpoint.h5") == []
    assert log_without_times(whole) == log_without_times(parts)
    assert any(name.endswith("_best.h5") for name in map(str, parts.iterdir()))
