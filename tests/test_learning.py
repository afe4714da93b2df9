"""One learning test: a broken target, loss, replay or schedule leaves CartPole near its random
score (about 22). With op determinism the run is the same every time on one machine and
TensorFlow build: the cartpole preset with seed 0 reaches 161.4 ± 32.7 over 10 test episodes
after 15,000 steps here (twice in a row, identical), so 100 leaves a margin for other CPUs."""
import json

from tests.conftest import run_main


def test_cartpole_learns_with_a_fixed_seed(tmp_path):
    trained = run_main("--config", "cartpole", "--steps", "15000", "--seed", "0",
                       "--run-dir", tmp_path, "--set", "tensorboard=0", "deterministic=1",
                       timeout=300)
    assert trained.returncode == 0, trained.stderr[-2000:]
    tested = run_main("--load", tmp_path / "checkpoint.h5", "--evaluate", "10", "--json")
    result = json.loads(tested.stdout.strip().splitlines()[-1])
    assert result["complete"] and result["mean"] >= 100, result
