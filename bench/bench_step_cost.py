"""The work of one training step early and late in a run, timed alternately in one process, so
the machine's drift (often more than 5 % within minutes here) cancels out: the thesis preset
trained `--early` steps (the replay memory full), then resumed to `--late` steps; both
checkpoints loaded with their replay memories; `learn()` and acting + env stepping (at
epsilon 0, so every step pays for the forward pass that is being compared) timed in rounds
that alternate which goes first. The model built first in a process runs ~5 % faster here, so the
timing runs twice, in two processes that build them in opposite orders, and the ratio is the
geometric mean of the two. Equal figures mean the run itself does not slow down.

    python bench/bench_step_cost.py --early 2000 --late 20000
"""
import argparse
import json
import math
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SETTINGS = ["--set", "eval_every=0", "tensorboard=0", "plot_every=0",
            "checkpoint_every=1000000000"]


def train(run_dir, steps, load=None):
    start = ["--load", load] if load else ["--seed", "0", "--run-dir", run_dir]
    subprocess.run([sys.executable, str(ROOT / "main.py"), *map(str, start), "--steps",
                    str(steps), *SETTINGS], check=True, capture_output=True)


def loaded(path):
    from keras_dqn import checkpoint
    from keras_dqn import building
    from keras_dqn.plugin import CORE
    meta, config = checkpoint.inspect(path)
    env, pipeline = CORE.make_env(config)
    agent = building.build_agent(CORE, config, pipeline, int(env.action_space.n))
    checkpoint.restore(path, agent, meta)
    observation, _ = env.reset(seed=0)
    pipeline.reset(observation)
    return agent, env, pipeline


def learn_seconds(subject, times=50):
    agent = subject[0]
    start = time.perf_counter()
    for _ in range(times):
        agent.learn()
    return (time.perf_counter() - start) / times


def act_seconds(subject, times=1000):
    """choose_action (epsilon 0: a forward pass every step) + env step + preprocessing."""
    agent, env, pipeline = subject
    agent.epsilon = 0.0  # greedy: the network's forward pass on every step
    start = time.perf_counter()
    for _ in range(times):
        observation, _, terminated, truncated, _ = env.step(agent.choose_action(pipeline.state))
        if terminated or truncated:
            observation, _ = env.reset()
            pipeline.reset(observation)
        else:
            pipeline.step(observation)
    return (time.perf_counter() - start) / times


def timed(early, late, rounds, late_first):
    """{path: {"learn": s, "act": s}} medians, both acting greedily (epsilon 0)."""
    from keras_dqn import building
    building.choose_cpu_kernels("auto", True)  # the kernels a CNN run gets (cpu_kernels=auto)
    building.quiet_tensorflow()
    first, second = (late, early) if late_first else (early, late)
    subjects = {first: loaded(first)}
    subjects[second] = loaded(second)
    for subject in subjects.values():
        learn_seconds(subject, 5), act_seconds(subject, 20)  # warm-up: traces and caches
    timings = {path: {"learn": [], "act": []} for path in subjects}
    for round_ in range(rounds):
        for path in ((first, second) if round_ % 2 == 0 else (second, first)):
            timings[path]["learn"].append(learn_seconds(subjects[path]))
            timings[path]["act"].append(act_seconds(subjects[path]))
    return {path: {k: statistics.median(v) for k, v in t.items()} for path, t in timings.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--early", type=int, default=2000)
    parser.add_argument("--late", type=int, default=20000)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--time", nargs=2, metavar="CHECKPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--late-first", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.time:  # a child: time the early and late checkpoints
        print(json.dumps(timed(*args.time, args.rounds, args.late_first)))
        return
    folder = Path(tempfile.mkdtemp())
    train(folder / "run", args.early)
    for name in ("checkpoint.h5", "checkpoint.replay.npz"):
        shutil.copy(folder / "run" / name, folder / name.replace("checkpoint", "early"))
    train(None, args.late - args.early, load=folder / "run" / "checkpoint.h5")
    early, late = str(folder / "early.h5"), str(folder / "run" / "checkpoint.h5")
    results = []
    for order in ([], ["--late-first"]):
        child = subprocess.run([sys.executable, __file__, "--rounds", str(args.rounds), "--time",
                                early, late, *order], check=True, capture_output=True, text=True)
        results.append(json.loads(child.stdout.strip().splitlines()[-1]))
    parts = []
    for part in ("learn", "act"):
        times = [(r[early][part], r[late][part]) for r in results]
        ratio = math.sqrt(math.prod(b / a for a, b in times))
        parts.append(f"{part} {1e3 * times[0][0]:.2f} -> {1e3 * times[0][1]:.2f} ms, built "
                     f"early first; {1e3 * times[1][0]:.2f} -> {1e3 * times[1][1]:.2f} ms, late "
                     f"first; {100 * (ratio - 1):+.1f} %")
    print(f"step cost at step {args.early:,} vs {args.late:,} (medians of {args.rounds} "
          f"alternating rounds): {'; '.join(parts)}")
    shutil.rmtree(folder)


if __name__ == "__main__":
    main()
