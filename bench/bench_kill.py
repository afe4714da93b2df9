"""Kill-anywhere trials: a CartPole run SIGKILLed at random moments (checkpoints every 150
steps, so many kills land mid-write), resumed from its newest checkpoint each time; every
newest checkpoint must load, and none may hold fewer steps than the one before.

    python bench/bench_kill.py --trials 20
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.test_reliability import kill_trials  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    start = time.time()
    with tempfile.TemporaryDirectory() as folder:
        checked = kill_trials(Path(folder), args.trials, args.seed)
    print(f"{args.trials} SIGKILL trials, {checked} newest checkpoints checked: all loaded, "
          f"none lost ({time.time() - start:.0f} s)")


if __name__ == "__main__":
    main()
