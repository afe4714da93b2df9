"""CarRacing speed: the raw env, our env stack, and the full training loop with 1 and 2 envs.

    python bench/bench_car_racing.py [--steps 2000] [--repeats 2]

Rates are in env frames per second (an agent step is 3 frames in the car_racing preset) and
agent steps per second. The full loop is `main.py --config car_racing` itself, timed from its
log.csv once learning has started (learn_start 1,000 steps); the 1-env and 2-env runs alternate
and medians are printed, since this machine's timings wander by +-25 %.
"""
import argparse
import csv
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def raw_env_rate(frames):
    import gymnasium as gym
    env = gym.make("CarRacing-v3")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(frames):
        action = np.array([rng.uniform(-1, 1), 1.0, 0.0], dtype=np.float32)
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    rate = frames / (time.perf_counter() - start)
    env.close()
    return rate


def stack_rate(agent_steps):
    """Our env stack alone (action table, repeat with render skipping, early stop off)."""
    import car_racing  # noqa: F401
    import environment
    from config import preset
    config = preset("car_racing").replace(max_negative_rewards=0)
    env, pipeline = environment.make_env(config)
    pipeline.reset(env.reset(seed=0)[0])
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(agent_steps):
        observation, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
        pipeline.step(observation)
        if terminated or truncated:
            pipeline.reset(env.reset()[0])
    rate = agent_steps / (time.perf_counter() - start)
    env.close()
    return rate


def loop_rate(num_envs, steps, seed):
    """Agent steps/s of `main.py --config car_racing` after learning starts."""
    with tempfile.TemporaryDirectory() as folder:
        command = [sys.executable, str(ROOT / "main.py"), "--config", "car_racing",
                   "--steps", str(1000 + steps), "--seed", str(seed), "--run-dir", folder,
                   "--set", f"num_envs={num_envs}", "memory_size=20000", "eval_every=0",
                   "tensorboard=false", "plot_every=0", "save_replay=false"]
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode:
            raise SystemExit(result.stderr[-2000:])
        with open(Path(folder) / "log.csv") as handle:
            rows = [r for r in csv.DictReader(handle) if int(r["steps"]) > 1100]
    first, last = rows[0], rows[-1]
    return ((int(last["steps"]) - int(first["steps"]))
            / (float(last["wall_time"]) - float(first["wall_time"])))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="timed agent steps per run")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    raw = [raw_env_rate(600) for _ in range(args.repeats)]
    stack = [stack_rate(300) for _ in range(args.repeats)]
    loops = {1: [], 2: []}
    for repeat in range(args.repeats):
        for num_envs in (1, 2):
            loops[num_envs].append(loop_rate(num_envs, args.steps, repeat))
            print(f"  run {repeat + 1}, {num_envs} env(s): {loops[num_envs][-1]:.1f} agent steps/s",
                  flush=True)
    raw_rate = statistics.median(raw)
    print(f"\n| what | agent steps/s | env frames/s | vs raw env |\n|---|---|---|---|")
    print(f"| raw CarRacing-v3, every frame rendered | - | {raw_rate:.0f} | 1.00x |")
    rows = [("our env stack (repeat 3, in-between frames not drawn)", statistics.median(stack))]
    rows += [(f"full loop, {n} env{'s' if n > 1 else ''}, learning", statistics.median(loops[n]))
             for n in (1, 2)]
    for name, rate in rows:
        print(f"| {name} | {rate:.1f} | {3 * rate:.0f} | {3 * rate / raw_rate:.2f}x |")
    print(f"\n2 envs vs 1 env (full loop): {statistics.median(loops[2]) / statistics.median(loops[1]):.2f}x")


if __name__ == "__main__":
    main()
