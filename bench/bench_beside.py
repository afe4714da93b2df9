"""Issue 40, item 3: the loop beside other work on the same cores (thread oversubscription).

Runs a preset's loop (main.py, as bench_limit.py runs it) alone and beside a load command,
alternating, and prints each run's agent steps/s, the CPU the loop and the rest of the machine
used meanwhile (from /proc/stat and the loop's own rusage; Linux), the medians and the ratio
beside/alone. Two CPU-bound processes sharing the cores fairly give each about half, so a ratio
well under 0.5 is oversubscription: threads spinning or waiting on threads that cannot run.

    python bench/bench_beside.py --preset atari100k --steps 700 --repeats 2
    python bench/bench_beside.py --env TF_NUM_INTRAOP_THREADS=1 --load "python load.py"

The default load is this project's test suite (`pytest -n 1`), started fresh for each run beside
and stopped (its whole process group) when the loop ends.
"""
import argparse
import json
import os
import resource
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

SUITE = f"{shlex.quote(sys.executable)} -m pytest -q -n 1 -p no:cacheprovider tests"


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
                        help="environment of the loop only (e.g. TF_NUM_INTRAOP_THREADS=1)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", dest="settings",
                        help="settings of the loop, as main.py's --set")
    parser.add_argument("--json", action="store_true", help="last stdout line: JSON")
    args = parser.parse_args(argv)
    if args.steps <= args.learn_start or args.repeats < 1 or args.warmup < 0:
        parser.error("--steps must exceed --learn-start, --repeats be at least 1 and --warmup "
                     "not negative")
    if not all("=" in item for item in args.env):
        parser.error("--env takes KEY=VALUE items")
    return args


def busy_jiffies():
    """(busy, total) CPU time of the whole machine so far, in clock ticks; None off Linux."""
    try:
        with open("/proc/stat") as stat:
            fields = [int(value) for value in stat.readline().split()[1:]]
    except OSError:
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    return sum(fields) - idle, sum(fields)


def children_cpu():
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def one_loop(config, args):
    """One loop run: steps/s, its wall time, the loop's CPU cores and the machine's in use."""
    before_machine, before_loop, start = busy_jiffies(), children_cpu(), time.perf_counter()
    summary, _ = bench_limit.run_loop(args.preset, config, args)
    wall, after_machine = time.perf_counter() - start, busy_jiffies()
    if "error" in summary:
        return summary
    row = {"steps_per_s": summary["steps"] / summary["loop_seconds"],
           "loop_cores": (children_cpu() - before_loop) / wall}
    if before_machine and after_machine:
        ticks = os.sysconf("SC_CLK_TCK")
        row["machine_cores"] = (after_machine[0] - before_machine[0]) / ticks / wall
    return row


def beside(config, args):
    """One loop run while the load runs, the load started fresh and stopped after."""
    load = subprocess.Popen(args.load, shell=True, cwd=bench_limit.ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(args.warmup)
        if load.poll() is not None:
            return {"error": f"the load ended (exit {load.returncode}) before the loop started: "
                             f"give a longer one or a shorter --warmup"}
        row = one_loop(config, args)
        if "error" not in row and load.poll() is not None:
            row["load_ended"] = True  # it ran for part of the loop only
        return row
    finally:
        try:
            os.killpg(load.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        load.wait()


def median(rows, key):
    values = [row[key] for row in rows if key in row]
    return statistics.median(values) if values else None


def main(argv=None):
    args = parse(argv)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    from keras_dqn.errors import UserError
    flag = "--preset: "
    try:  # an unknown preset or setting is one line, before anything runs
        bench_limit.preset_config(args.preset)
        flag = ""  # the --set messages name the setting
        config = bench_limit.preset_config(args.preset, args.settings)
        config.validate()
    except UserError as error:
        print(f"error: {flag}{error}", file=sys.stderr)
        sys.exit(2)
    os.environ.update(dict(item.split("=", 1) for item in args.env))  # the loops inherit it
    from keras_dqn.precision import cpu_flags
    flags = sorted(cpu_flags() & set(bench_limit.FLAGS))
    print(f"CPU: {bench_limit.cpu_model()} ({os.cpu_count()} CPUs); flags: {' '.join(flags)}; "
          f"{args.preset}, {args.steps} agent steps (learn_start {args.learn_start})"
          + (f"; loop env {' '.join(args.env)}" if args.env else ""))
    print(f"load: {args.load}")
    runs = {"alone": [], "beside": []}
    for repeat in range(args.repeats):
        for kind in runs:
            row = one_loop(config, args) if kind == "alone" else beside(config, args)
            if "error" in row:
                print(f"error: {kind}: {row['error']}", file=sys.stderr)
                sys.exit(1)
            runs[kind].append(row)
            cores = ", ".join(f"{key} {row[key]:.2f}" for key in ("loop_cores", "machine_cores")
                              if key in row)
            print(f"{kind} {repeat + 1}: {row['steps_per_s']:.2f} agent steps/s ({cores})"
                  + ("; the load ended during the loop" if row.get("load_ended") else ""),
                  flush=True)
    alone, near = median(runs["alone"], "steps_per_s"), median(runs["beside"], "steps_per_s")
    print(f"median: alone {alone:.2f}, beside {near:.2f} agent steps/s: {near / alone:.2f}x "
          f"(about 0.5x is a fair share of the cores)")
    if args.json:
        print(json.dumps({"preset": args.preset, "env": args.env, "load": args.load, **runs,
                          "ratio": near / alone}))


if __name__ == "__main__":
    main()
