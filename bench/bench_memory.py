"""Flat memory and speed: the thesis preset trained until its replay memory is full and then
as long again, sampling the process's RSS every second; steps/s from log.csv. After the memory
is full RSS should grow by at most 2 % and steps/s drop by at most 5 %.

    python bench/bench_memory.py --steps 6000
"""
import argparse
import csv
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def rss_bytes(pid):
    with open(f"/proc/{pid}/status") as handle:
        for line in handle:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def rate(rows):
    """env steps per second of wall time across `rows` of log.csv."""
    steps = int(rows[-1]["steps"]) - int(rows[0]["steps"])
    return steps / (float(rows[-1]["wall_time"]) - float(rows[0]["wall_time"]))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--memory", type=int, default=1024, help="replay memory_size (thesis)")
    args = parser.parse_args()
    run_dir = Path(tempfile.mkdtemp())
    process = subprocess.Popen(
        [sys.executable, str(ROOT / "main.py"), "--steps", str(args.steps), "--seed", "0",
         "--run-dir", str(run_dir), "--set", f"memory_size={args.memory}", "eval_every=0",
         "tensorboard=0", "plot_every=0", "checkpoint_every=1000000000", "save_replay=0"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    samples = []  # (seconds, rss)
    start = time.time()
    while process.poll() is None:
        try:
            samples.append((time.time() - start, rss_bytes(process.pid)))
        except OSError:
            break
        time.sleep(1.0)
    rows = list(csv.DictReader(open(run_dir / "log.csv")))
    full = next(i for i, r in enumerate(rows) if int(r["steps"]) >= args.memory)
    full_time = float(rows[full]["wall_time"])
    # RSS: when the memory is full (the first sample after that row's wall time) vs the end
    offset = samples[-1][0] - float(rows[-1]["wall_time"])  # process start-up before the loop
    at_full = next(rss for t, rss in samples if t - offset >= full_time)
    at_end = max(rss for t, rss in samples[-5:])
    half = full + (len(rows) - full) // 2
    early, late = rate(rows[full:half + 1]), rate(rows[half:])
    print(f"thesis preset, memory {args.memory:,}, {args.steps:,} steps, {len(rows)} episodes")
    print(f"RSS when the memory is full {at_full / 1e6:,.0f} MB, at the end {at_end / 1e6:,.0f} MB: "
          f"{100 * (at_end / at_full - 1):+.1f} %")
    print(f"steps/s after full: first half {early:.1f}, second half {late:.1f}: "
          f"{100 * (late / early - 1):+.1f} %")


if __name__ == "__main__":
    main()
