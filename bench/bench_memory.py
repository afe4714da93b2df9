"""Flat memory and speed: the thesis preset trained until its replay memory is full and then
many times as long again, sampling the process's RSS, CPU time and the steps logged so far
five times a second. After the memory is full RSS should grow by at most 2 % and steps/s drop
by at most 5 %.

RSS is compared between the first sample once the memory is full and the last sample taken
inside the training loop (before the final episode's row: the run's last plot imports
matplotlib, which is not growth). Steps/s are medians of the per-episode rates in the two
halves after the memory is full (one slow episode on a busy machine does not move a median),
per second of wall time and per second of the process's CPU time. A shared machine's speed
drifts by more than 5 % within minutes, so the run is repeated and medians are reported;
`bench/bench_step_cost.py` times the work of a step early and late in one process instead.

    python bench/bench_memory.py --steps 20000 --repeats 3
"""
import argparse
import csv
import os
import statistics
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


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as handle:
        fields = handle.read().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def read_rows(path):
    try:
        with open(path) as handle:
            return list(csv.DictReader(handle))
    except OSError:
        return []


def logged_steps(path):
    rows = read_rows(path)
    return int(rows[-1]["steps"]) if rows else 0


def rates(marks):
    """env steps per second between consecutive (steps, seconds) marks."""
    return [(b[0] - a[0]) / max(b[1] - a[1], 1e-9) for a, b in zip(marks, marks[1:])]


def halves(values):
    return (statistics.median(values[:len(values) // 2]),
            statistics.median(values[len(values) // 2:]))


def measure(steps, memory, seed):
    """One run: (RSS change, wall-time rate change, CPU-time rate change) after the memory is
    full, as fractions; prints the run's figures."""
    run_dir = Path(tempfile.mkdtemp())
    process = subprocess.Popen(
        [sys.executable, str(ROOT / "main.py"), "--steps", str(steps), "--seed", str(seed),
         "--run-dir", str(run_dir), "--set", f"memory_size={memory}", "eval_every=0",
         "tensorboard=0", "plot_every=0", "checkpoint_every=1000000000", "save_replay=0"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = run_dir / "log.csv"
    samples = []  # (rss, cpu seconds, wall seconds, steps logged), when a new row appears
    logged = 0
    while process.poll() is None:
        try:
            steps_now = logged_steps(log)
            if steps_now != logged or not samples:
                samples.append((rss_bytes(process.pid), cpu_seconds(process.pid), time.time(),
                                steps_now))
                logged = steps_now
        except OSError:
            break
        time.sleep(0.2)
    rows = read_rows(log)
    full = next(i for i, r in enumerate(rows) if int(r["steps"]) >= memory)
    after = [s for s in samples if int(rows[full]["steps"]) <= s[3] < int(rows[-1]["steps"])]
    at_full, at_end = after[0][0], after[-1][0]
    wall = halves(rates([(s[3], s[2]) for s in after]))
    cpu = halves(rates([(s[3], s[1]) for s in after]))
    print(f"seed {seed}: {steps:,} steps, {len(rows)} episodes, memory ({memory:,}) full at "
          f"episode {full + 1}; RSS {at_full / 1e6:,.0f} -> {at_end / 1e6:,.0f} MB "
          f"({100 * (at_end / at_full - 1):+.1f} %); median episode steps/s, first vs second "
          f"half: wall {wall[0]:.1f} -> {wall[1]:.1f} ({100 * (wall[1] / wall[0] - 1):+.1f} %), "
          f"CPU {cpu[0]:.1f} -> {cpu[1]:.1f} ({100 * (cpu[1] / cpu[0] - 1):+.1f} %)", flush=True)
    return at_end / at_full - 1, wall[1] / wall[0] - 1, cpu[1] / cpu[0] - 1


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--memory", type=int, default=1024, help="replay memory_size (thesis)")
    parser.add_argument("--repeats", type=int, default=3, help="runs; medians are reported")
    args = parser.parse_args()
    runs = [measure(args.steps, args.memory, seed) for seed in range(args.repeats)]
    rss, wall, cpu = (100 * statistics.median(values) for values in zip(*runs))
    print(f"thesis preset, median of {args.repeats} runs after the replay memory is full: "
          f"RSS {rss:+.1f} % (target <= +2 %); steps/s {wall:+.1f} % of wall time, "
          f"{cpu:+.1f} % of CPU time (target >= -5 %)")


if __name__ == "__main__":
    main()
