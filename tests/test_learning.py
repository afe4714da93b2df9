"""One learning test: a broken target, loss, replay or schedule leaves CartPole near its random
score (about 22). With op determinism the run is the same every time on one machine and
TensorFlow build: the cartpole preset with seed 0 reaches 151.5 ± 5.4 in its own final test
of 10 episodes after 15,000 steps here, so 100 leaves a margin for other CPUs. The final test
is the run's own, so the test pays one fresh process, not two."""
import json

from tests.conftest import run_main


def test_cartpole_learns_with_a_fixed_seed(tmp_path):
    trained = run_main("--config", "cartpole", "--steps", "15000", "--seed", "0",
                       "--run-dir", tmp_path, "--set", "tensorboard=0", "deterministic=1",
                       "final_eval_episodes=10", "--json", timeout=600)
    assert trained.returncode == 0, trained.stderr[-2000:]
    result = json.loads(trained.stdout.strip().splitlines()[-1])["final_eval"]
    assert result["complete"] and result["episodes"] == 10 and result["mean"] >= 100, result
