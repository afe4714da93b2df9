"""Issue 40, item 3: the loop beside other work on the same cores (thread oversubscription).

Runs a preset's loop (main.py, as bench_limit.py runs it) alone and beside a load command,
alternating, and prints each run's agent steps/s, the cores the loop used (its process's CPU
time over the loop's wall time) and its agent steps per CPU-second, then the medians. Beside a
load the loop gets fewer cores, so its steps/s fall; its steps per CPU-second should not: a
ratio of those well under 1 is oversubscription, CPU burnt by threads spinning or waiting on
threads that cannot run.

    python bench/bench_beside.py --preset atari100k --steps 700 --repeats 3
    python bench/bench_beside.py --env TF_NUM_INTRAOP_THREADS=1 --load "python load.py"

The default load is the README's test command (`python -m pytest -q`, its workers on every
core), started fresh for each run beside (so the loop always meets the suite's first minutes)
and stopped, its whole process group, when the loop ends. The files whose tests start
processes of their own sessions (this bench's, the sweep's) are left out of it: stopping the
group would not reach those.
"""
import argparse
import json
import os
import shlex
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import bench_limit  # noqa: E402

SUITE = (f"{shlex.quote(sys.executable)} -m pytest -q -p no:cacheprovider "
         f"--ignore tests/test_bench_beside.py --ignore tests/test_sweep.py tests")


def parse(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="atari100k")
    parser.add_argument("--steps", type=int, default=700, help="agent steps of each loop run")
    parser.add_argument("--learn-start", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=2, help="pairs of runs (alone, beside)")
    parser.add_argument("--load", default=SUITE, help="the command run beside (shell syntax)")
    parser.add_argument("--warmup", type=float, default=15.0,
                        help="seconds the load runs before the loop starts")
    parser.add_argument("--env", nargs="+", default=[], metavar="KEY=VALUE",
                        help="the loop's environment, not the load's (e.g. "
                             "TF_NUM_INTRAOP_THREADS=1)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", dest="settings",
                        help="settings of the loop, as main.py's --set")
    parser.add_argument("--json", action="store_true", help="last stdout line: JSON")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.warmup < 0:
        parser.error("--repeats must be at least 1 and --warmup not negative")
    if not all(item.partition("=")[0] and item.partition("=")[1] for item in args.env):
        parser.error("--env takes KEY=VALUE items")
    return args


def one_loop(config, args, env):
    """One loop run's agent steps/s, cores and steps per CPU-second, or its error."""
    summary, _ = bench_limit.run_loop(args.preset, config, args, env)
    if "error" in summary:
        return summary
    if not summary["training_count"]:
        return {"error": f"no gradient step in {summary['steps']} agent steps: give --steps "
                         f"above the loop's learn_start"}
    return {"steps_per_s": summary["steps"] / summary["loop_seconds"],
            "cores": summary["loop_cpu_seconds"] / summary["loop_seconds"],
            "steps_per_cpu_s": summary["steps"] / summary["loop_cpu_seconds"]}


def beside(config, args, env):
    """One loop run while the load runs, the load started fresh and stopped after."""
    load = subprocess.Popen(args.load, shell=True, cwd=bench_limit.ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(args.warmup)
        if load.poll() is not None:
            return {"error": f"the load ended (exit {load.returncode}) before the loop started: "
                             f"give a longer one or a shorter --warmup"}
        row = one_loop(config, args, env)
        if "error" not in row and load.poll() is not None:
            row["load_ended"] = True  # it ran for part of the loop only
        return row
    finally:
        try:
            os.killpg(load.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        load.wait()


def stop_on_signals():
    """SIGTERM and SIGHUP end the bench as Ctrl-C does, through `beside`'s cleanup."""
    def stop(signum, frame):
        raise KeyboardInterrupt
    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, stop)


def report(runs):
    medians = {kind: {key: statistics.median(row[key] for row in rows) for key in rows[0]
                      if key != "load_ended"} for kind, rows in runs.items()}
    alone, near = medians["alone"], medians["beside"]
    print(f"medians: alone {alone['steps_per_s']:.2f} agent steps/s on {alone['cores']:.2f} "
          f"cores, beside {near['steps_per_s']:.2f} on {near['cores']:.2f}: steps/s "
          f"{near['steps_per_s'] / alone['steps_per_s']:.2f}x, per CPU-second "
          f"{near['steps_per_cpu_s'] / alone['steps_per_cpu_s']:.2f}x (1.00x: no CPU lost to "
          f"the sharing)")
    return medians


def measure(config, args, env):
    runs = {"alone": [], "beside": []}
    for repeat in range(args.repeats):
        for kind in runs:
            row = one_loop(config, args, env) if kind == "alone" else beside(config, args, env)
            if "error" in row:
                print(f"error: {kind}: {row['error']}", file=sys.stderr)
                sys.exit(1)
            runs[kind].append(row)
            print(f"{kind} {repeat + 1}: {row['steps_per_s']:.2f} agent steps/s on "
                  f"{row['cores']:.2f} cores, {row['steps_per_cpu_s']:.2f} per CPU-second"
                  + ("; the load ended during the loop" if row.get("load_ended") else ""),
                  flush=True)
    return runs


def main(argv=None):
    args = parse(argv)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    # cpu_kernels is a setting like any here: the loop is all this bench measures
    [config] = bench_limit.checked_configs([args.preset], args.settings, "--preset", refused=())
    applied = bench_limit.loop_settings(config, args)
    env = {**os.environ, **dict(item.split("=", 1) for item in args.env)}
    print(f"{bench_limit.cpu_line()[0]}; {args.preset}, {args.steps} agent steps (learn_start "
          f"{applied['learn_start']})" + (f"; the loop's env {' '.join(args.env)}"
                                          if args.env else ""))
    print(f"load: {args.load}", flush=True)
    stop_on_signals()
    try:
        runs = measure(config, args, env)
    except KeyboardInterrupt:
        print("stopped: no result", file=sys.stderr)
        sys.exit(130)
    medians = report(runs)
    if args.json:
        print(json.dumps({"preset": args.preset, "env": args.env, "load": args.load, **runs,
                          "medians": medians}))


if __name__ == "__main__":
    main()
