"""The MountainCar assignment's preset and the zoo presets."""
import json

import numpy as np
import pytest

from tests.conftest import run_here


def test_mountain_car_checkpoint_maps_raw_observations_in_plain_keras(tmp_path):
    trained = run_here("--config", "mountain_car", "--steps", "300", "--seed", "0",
                       "--run-dir", tmp_path, "--set", "learn_start=128", "eval_every=0",
                       "--json")
    assert trained.returncode == 0, trained.stderr[-2000:]
    summary = json.loads(trained.stdout.strip().splitlines()[-1])
    assert summary["training_count"] > 0
    import keras
    model = keras.models.load_model(tmp_path / "checkpoint.h5", compile=False)
    assert model.count_params() == 1_251  # the assignment's summary table: 96 + 1,056 + 99
    raw = np.array([[-0.5, 0.0], [0.6, 0.07]], np.float32)  # as MountainCar-v0 gives them
    q = model(raw).numpy()
    assert q.shape == (2, 3) and np.isfinite(q).all()
    # the normalisation is inside the model: the box's corner maps to (1, 1)
    assert model.get_layer("normalize")(raw).numpy()[1] == pytest.approx([1.0, 1.0])
    plotted = run_here("plot", tmp_path, tmp_path, "--out", tmp_path / "seeds.png")
    assert plotted.returncode == 0, plotted.stderr[-2000:]
    assert (tmp_path / "seeds.png").stat().st_size > 1000


def test_normalize_inputs_needs_finite_bounds(tmp_path):
    refused = run_here("--config", "cartpole_zoo", "--steps", "10", "--run-dir", tmp_path,
                       "--set", "normalize_inputs=1")
    assert refused.returncode == 2
    assert "no finite bounds" in refused.stderr and "Traceback" not in refused.stderr


def test_mellowmax_and_double_dqn_are_refused_together(tmp_path):
    refused = run_here("--config", "mountain_car", "--steps", "10", "--run-dir", tmp_path,
                       "--set", "operator=mellowmax")
    assert refused.returncode == 2 and "double_dqn" in refused.stderr


def test_max_steps_ends_the_run_with_a_final_test_on_the_best_weights(tmp_path):
    trained = run_here("--config", "cartpole_zoo", "--seed", "0", "--run-dir", tmp_path,
                       "--set", "max_steps=600", "learn_start=256", "eval_every=300",
                       "eval_episodes=2", "final_eval_episodes=3", "--json")
    assert trained.returncode == 0, trained.stderr[-2000:]
    summary = json.loads(trained.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 600  # no --steps: the preset's budget stopped it
    assert summary["final_eval"]["episodes"] == 3 and "solved" in summary["final_eval"]
    assert "Final evaluation with the best weights" in trained.stdout
    assert "threshold 475" in trained.stdout
