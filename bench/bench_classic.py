"""Classic control, the full loop side by side with Stable-Baselines3's DQN, in one run.

Both train with rl-baselines3-zoo's DQN settings (the `*_zoo` presets) on the same env, seed and
step budget, with no evaluation during training; then each plays one test at epsilon 0
(`--test-episodes`, 20 by default) and saves its model. Two timers: the learning loop alone
(SB3's `model.learn`, our `train`'s loop) and the whole process as a user waits for it
(start-up, imports, the loop, the test, the save). Printed: steps/s, wall times, the test's mean ± std, and the ratios to SB3.
The assignment preset (`mountain_car`, the 2-32-32-3 network) runs beside them with its own
settings. Medians over `--repeats`; runs alternate ours / SB3.

    python bench/bench_classic.py --envs cartpole,mountain_car --repeats 1
"""
import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from sb3 import ensure_sb3, timed_process  # noqa: E402

CASES = {  # name: (our preset, SB3 env id); SB3 takes the zoo block from our preset's values
    "cartpole": ("cartpole_zoo", "CartPole-v1"),
    "mountain_car": ("mountain_car_zoo", "MountainCar-v0"),
    "assignment": ("mountain_car", None),
}

OURS_SETTINGS = ["eval_every=0", "plot_every=0", "save_replay=0", "checkpoint_every=1000000000",
                 "tensorboard=0"]

SB3 = r"""
import json, sys, tempfile, time
import gymnasium as gym, numpy as np, torch, stable_baselines3
from stable_baselines3 import DQN
from stable_baselines3.common.evaluation import evaluate_policy
env_id, seed, zoo, episodes = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3]), int(sys.argv[4])
steps = zoo.pop("n_timesteps")
model = DQN("MlpPolicy", gym.make(env_id), seed=seed, verbose=0,
            policy_kwargs={"net_arch": [256, 256]}, **zoo)
start = time.perf_counter()
model.learn(total_timesteps=steps)
loop = time.perf_counter() - start
mean, std = evaluate_policy(model, gym.make(env_id), n_eval_episodes=episodes, deterministic=True)
model.save(tempfile.mkdtemp() + "/model")
print(json.dumps({"loop": loop, "mean": float(mean), "std": float(std),
                  "torch": torch.__version__, "sb3": stable_baselines3.__version__}))
"""


def zoo_block(preset_name):
    """The zoo's hyperparameters, read back from our preset (one source of truth)."""
    from keras_dqn.presets import PRESETS
    c = PRESETS[preset_name]
    fraction = (c.epsilon - c.epsilon_min) / (c.epsilon_decay * c.max_steps)
    return {"n_timesteps": c.max_steps, "learning_rate": c.learning_rate,
            "batch_size": c.batch_size, "buffer_size": c.memory_size,
            "learning_starts": c.learn_start, "gamma": c.discount_factor,
            "target_update_interval": c.target_update_every, "train_freq": c.train_every,
            "gradient_steps": -1 if c.gradient_steps is None else c.gradient_steps, "exploration_fraction": round(fraction, 6),
            "exploration_final_eps": c.epsilon_min}


def ours(preset_name, seed, episodes):
    """`python main.py --config PRESET` as a user runs it: training, then the test."""
    from keras_dqn.presets import PRESETS
    with tempfile.TemporaryDirectory() as folder:
        summary, whole = timed_process(
            [sys.executable, str(ROOT / "main.py"), "--config", preset_name, "--seed", str(seed),
             "--run-dir", folder + "/run", "--json", "--set", *OURS_SETTINGS,
             f"final_eval_episodes={episodes}"])
    test = summary["final_eval"]
    return {"steps": PRESETS[preset_name].max_steps, "loop": summary["loop_seconds"],
            "whole": whole, "mean": test["mean"], "std": test["std"]}


def sb3(python, env_id, seed, block, episodes):
    result, whole = timed_process([str(python), "-c", SB3, env_id, str(seed), json.dumps(block),
                                   str(episodes)])
    return {**result, "steps": block["n_timesteps"], "whole": whole}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default="cartpole,mountain_car,assignment")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--no-sb3", action="store_true")
    parser.add_argument("--test-episodes", type=int, default=20,
                        help="the one test at the end, both sides (epsilon 0)")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    python = None if args.no_sb3 else ensure_sb3()
    rows = []
    for name in args.envs.split(","):
        preset_name, sb3_env = CASES[name]
        runs = {"ours": [], "sb3": []}
        for repeat in range(args.repeats):
            runs["ours"].append(ours(preset_name, args.seed, args.test_episodes))
            if python and sb3_env:
                runs["sb3"].append(sb3(python, sb3_env, args.seed, zoo_block(preset_name),
                                       args.test_episodes))
            print(f"{name} repeat {repeat + 1}: " + json.dumps(
                {k: v[-1] for k, v in runs.items() if v}), flush=True)
        rows.append((name, preset_name, runs))
    print(f"\nseed {args.seed}, median of {args.repeats} ({os.cpu_count()} CPUs); "
          f"test: {args.test_episodes} episodes, epsilon 0")
    print("| case | loop | steps/s (learning loop) | vs SB3 | whole process (s) | vs SB3 | "
          "test of each repeat |")
    print("|---|---|---|---|---|---|---|")
    for name, preset_name, runs in rows:
        def median(loop, key):
            return statistics.median(r[key] for r in runs[loop]) if runs[loop] else None
        base_loop, base_whole = median("sb3", "loop"), median("sb3", "whole")
        for loop, results in runs.items():
            if not results:
                continue
            rate = results[0]["steps"] / median(loop, "loop")
            whole = median(loop, "whole")
            test = " / ".join(f"{r['mean']:.1f} ± {r['std']:.1f}" for r in results)
            label = f"ours ({preset_name})" if loop == "ours" else "SB3 DQN"
            ratios = ((f"{base_loop / median(loop, 'loop'):.2f}x", f"{base_whole / whole:.2f}x")
                      if base_loop and loop == "ours" else ("", ""))
            print(f"| {name} | {label} | {rate:,.0f} | {ratios[0]} | {whole:.1f} | {ratios[1]} | "
                  f"{test} |")


if __name__ == "__main__":
    main()
