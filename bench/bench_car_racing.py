"""CarRacing speed: the raw env, our env stack, and the full training loop with 1 and 2 envs.

    python bench/bench_car_racing.py [--steps 2000] [--repeats 2]

Rates are in env frames per second (an agent step is 3 frames in the car_racing preset) and
agent steps per second. The raw env and our env stack are driven by the same actions, drawn as
the preset explores (gas-biased, each held for 3 frames); the full loop uses the preset as it
is, its 150,000-transition replay memory included. The full loop is `main.py --config car_racing` itself, timed from its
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


def preset_actions(count, seed=0):
    """`count` action indices drawn as the preset explores (gas-biased: a gas action 15x as
    often as each other), the distribution of the timed loop's steps (epsilon ~0.97-0.99)."""
    from keras_dqn.car_racing.car_dqn import gas_weights
    from keras_dqn.car_racing.settings import PRESET as config
    weights = gas_weights(config, config.car_actions)
    return np.random.default_rng(seed).choice(len(weights), size=count, p=weights)


def raw_env_rate(frames):
    """The raw continuous env, every frame rendered, driven by the preset's action table and
    exploration distribution, each action held for the preset's 3 frames."""
    import gymnasium as gym
    from keras_dqn.car_racing.car_dqn import action_table
    from keras_dqn.car_racing.settings import PRESET as config
    table = action_table(config.car_actions)
    env = gym.make("CarRacing-v3")
    env.reset(seed=0)
    actions = preset_actions(frames // config.action_repeat + 1)
    start = time.perf_counter()
    for frame in range(frames):
        action = table[actions[frame // config.action_repeat]]
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    rate = frames / (time.perf_counter() - start)
    env.close()
    return rate


def stack_rate(agent_steps):
    """Our env stack alone (action table, repeat with render skipping, early stop off), the
    same actions as the raw env."""
    from keras_dqn.car_racing.car_dqn import make_car_env
    from keras_dqn.car_racing.settings import PRESET
    config = PRESET.replace(max_negative_rewards=0)
    env, pipeline = make_car_env(config)
    pipeline.reset(env.reset(seed=0)[0])
    actions = preset_actions(agent_steps)
    start = time.perf_counter()
    for action in actions:
        observation, _, terminated, truncated, _ = env.step(int(action))
        pipeline.step(observation)
        if terminated or truncated:
            pipeline.reset(env.reset()[0])
    rate = agent_steps / (time.perf_counter() - start)
    env.close()
    return rate


def loop_command(num_envs, steps, seed, folder, memory=None, extra=()):
    """`main.py --config car_racing` as the bench runs it: the preset's own replay memory
    (150,000) unless `memory` asks for another, no evaluations, plots or replay saving."""
    extra = [*([f"memory_size={memory}"] if memory else []), *extra]
    return [sys.executable, str(ROOT / "main.py"), "--config", "car_racing",
            "--steps", str(1000 + steps), "--seed", str(seed), "--run-dir", str(folder),
            "--set", f"num_envs={num_envs}", "eval_every=0", "tensorboard=false", "plot_every=0",
            "save_replay=false", *extra]


def loop_rate(num_envs, steps, seed, memory=None, extra=()):
    """Agent steps/s of `main.py --config car_racing` after learning starts."""
    with tempfile.TemporaryDirectory() as folder:
        result = subprocess.run(loop_command(num_envs, steps, seed, Path(folder) / "run", memory,
                                             extra), capture_output=True, text=True)
        if result.returncode:
            raise SystemExit(result.stderr[-2000:])
        with open(Path(folder) / "run" / "log.csv") as handle:
            rows = [r for r in csv.DictReader(handle) if int(r["steps"]) > 1100]
    first, last = rows[0], rows[-1]
    return ((int(last["steps"]) - int(first["steps"]))
            / (float(last["wall_time"]) - float(first["wall_time"])))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="timed agent steps per run")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--memory", type=int, help="also time 2 envs with this replay size")
    parser.add_argument("--also", nargs="+", metavar="SETTING",
                        help="also time 2 envs with these settings (e.g. learner_thread=1)")
    args = parser.parse_args()
    raw = [raw_env_rate(600) for _ in range(args.repeats)]
    stack = [stack_rate(300) for _ in range(args.repeats)]
    loops = {1: [], 2: [], "memory": [], "also": []}
    for repeat in range(args.repeats):
        for num_envs in (1, 2):
            loops[num_envs].append(loop_rate(num_envs, args.steps, repeat))
            print(f"  run {repeat + 1}, {num_envs} env(s): {loops[num_envs][-1]:.1f} agent steps/s",
                  flush=True)
        if args.memory:
            loops["memory"].append(loop_rate(2, args.steps, repeat, args.memory))
            print(f"  run {repeat + 1}, 2 envs, memory {args.memory:,}: "
                  f"{loops['memory'][-1]:.1f} agent steps/s", flush=True)
        if args.also:
            loops["also"].append(loop_rate(2, args.steps, repeat, extra=args.also))
            print(f"  run {repeat + 1}, 2 envs, {' '.join(args.also)}: "
                  f"{loops['also'][-1]:.1f} agent steps/s", flush=True)
    raw_rate = statistics.median(raw)
    print("\n| what | agent steps/s | env frames/s | vs raw env |\n|---|---|---|---|")
    print(f"| raw CarRacing-v3, every frame rendered, the preset's actions | "
          f"{raw_rate / 3:.1f} | {raw_rate:.0f} | 1.00x |")
    rows = [("our env stack (repeat 3, in-between frames not drawn)", statistics.median(stack))]
    rows += [(f"full loop, {n} env{'s' if n > 1 else ''}, learning", statistics.median(loops[n]))
             for n in (1, 2)]
    if args.memory:
        rows.append((f"full loop, 2 envs, learning, memory {args.memory:,}",
                     statistics.median(loops["memory"])))
    if args.also:
        rows.append((f"full loop, 2 envs, learning, {' '.join(args.also)}",
                     statistics.median(loops["also"])))
    for name, rate in rows:
        print(f"| {name} | {rate:.1f} | {3 * rate:.0f} | {3 * rate / raw_rate:.2f}x |")
    print(f"\n2 envs vs 1 env (full loop): {statistics.median(loops[2]) / statistics.median(loops[1]):.2f}x")


if __name__ == "__main__":
    main()
