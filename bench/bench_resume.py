"""Resume equals uninterrupted: a run stopped with SIGINT at random moments (inside
evaluations too) and resumed with --load each time, against the same run done at once, same
seed, deterministic mode. Compared: weights, target and optimizer arrays, epsilon, counters,
RNG states, the game in progress, the replay memory and the log (all but wall times).

    python bench/bench_resume.py --trials 5
"""
import argparse
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from keras_dqn import checkpoint  # noqa: E402
from tests.test_resume import RESUMABLE, log_without_times  # noqa: E402

PACMAN = ["--set", "tensorboard=0", "deterministic=1", "plot_every=0", "memory_size=400",
          "learn_start=100", "checkpoint_every=250", "max_steps=800", "eval_every=400",
          "eval_episodes=none", "eval_frames=300", "final_eval_episodes=0"]
CASES = {"CartPole-v1": ["--config", "cartpole", *RESUMABLE], "Ms. Pac-Man": PACMAN}


def main_py(*args):
    return [sys.executable, str(ROOT / "main.py"), *map(str, args)]


def stopped_run(run_dir, args, rng, stops):
    """The run, SIGINTed up to `stops` times at random moments and resumed each time until its
    budget is spent; returns how many stops landed, and how many of them inside an evaluation."""
    landed = in_eval = 0
    while True:
        start = ["--load", run_dir / "checkpoint.h5", "--set", "deterministic=1"] if landed \
            else ["--seed", "0", "--run-dir", run_dir, *args]
        process = subprocess.Popen(main_py(*start), stdout=subprocess.PIPE, text=True)
        seen = ""
        if landed < stops:
            for line in process.stdout:  # past TensorFlow's start-up
                seen += line
                if line.startswith(("Eps: ", "Evaluating", "resumed the game")):
                    break
            time.sleep(rng.uniform(0.0, 2.5))
            process.send_signal(signal.SIGINT)
        out, _ = process.communicate(timeout=600)
        out = seen + out
        if process.returncode != 0:
            raise SystemExit(f"{run_dir.name}: exit {process.returncode}")
        if "SIGINT" not in out:
            return landed, in_eval
        landed += 1
        before = out[:out.index("SIGINT")]
        in_eval += before.rfind("Evaluating at") > before.rfind("Evaluation at")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=5, help="stopped runs per env")
    parser.add_argument("--stops", type=int, default=3, help="SIGINTs per stopped run, at most")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng, started, results = random.Random(args.seed), time.time(), []
    with tempfile.TemporaryDirectory() as folder:
        for name, run_args in CASES.items():
            whole = Path(folder) / f"{name}-whole"
            subprocess.run(main_py("--seed", "0", "--run-dir", whole, *run_args), check=True,
                           capture_output=True)
            equal, landed, in_eval = 0, 0, 0
            for trial in range(args.trials):
                parts = Path(folder) / f"{name}-{trial}"
                stops, inside = stopped_run(parts, run_args, rng, args.stops)
                landed, in_eval = landed + stops, in_eval + inside
                differs = checkpoint.differences(whole / "checkpoint.h5", parts / "checkpoint.h5")
                if log_without_times(whole) != log_without_times(parts):
                    differs.append("log.csv")
                equal += not differs
                if differs:
                    print(f"{name} trial {trial}: differs in {', '.join(differs[:8])}", flush=True)
            results.append(equal == args.trials)
            print(f"{name}: {equal}/{args.trials} stopped-and-resumed runs identical to the "
                  f"uninterrupted one ({landed} SIGINTs landed, {in_eval} inside an evaluation)",
                  flush=True)
    print(f"resume equals uninterrupted: {'yes' if all(results) else 'NO'} "
          f"({time.time() - started:.0f} s)")


if __name__ == "__main__":
    main()
