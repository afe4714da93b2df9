"""One learning test: a broken target, loss, replay or schedule leaves CartPole near its random
score (about 22); the cartpole preset with seed 0 reaches about 150 in 15,000 steps."""
import json

from tests.conftest import run_main


def test_cartpole_learns_with_a_fixed_seed(tmp_path):
    trained = run_main("--config", "cartpole", "--steps", "15000", "--seed", "0",
                       "--run-dir", tmp_path, "--set", "tensorboard=0", timeout=300)
    assert trained.returncode == 0, trained.stderr[-2000:]
    tested = run_main("--load", tmp_path / "checkpoint.h5", "--evaluate", "10", "--json")
    result = json.loads(tested.stdout.strip().splitlines()[-1])
    assert result["mean"] >= 100, result
