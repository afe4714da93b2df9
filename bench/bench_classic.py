"""Classic control, the full loop side by side with Stable-Baselines3's DQN, in one run.

Both train with rl-baselines3-zoo's DQN settings (the `*_zoo` presets) on the same env, seed and
step budget, with no evaluation during training; then each plays 100 test episodes with epsilon
0. Printed: training steps/s, wall time, the test's mean ± std, and our speed over SB3's.
The assignment preset (`mountain_car`, the 2-32-32-3 network) runs beside them with its own
settings. Medians over `--repeats`; runs alternate ours / SB3.

    python bench/bench_classic.py --envs cartpole,mountain_car --repeats 1
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from sb3 import ensure_sb3, run_sb3  # noqa: E402

CASES = {  # name: (our preset, SB3 env id); SB3 takes the zoo block from our preset's values
    "cartpole": ("cartpole_zoo", "CartPole-v1"),
    "mountain_car": ("mountain_car_zoo", "MountainCar-v0"),
    "assignment": ("mountain_car", None),
}

OURS = r"""
import json, sys, tempfile, time
sys.path.insert(0, sys.argv[1])
import main, lanes, training
args = main.parse_args(["--config", sys.argv[2], "--seed", sys.argv[3], "--set", "eval_every=0",
                        "plot_every=0", "save_replay=0", "checkpoint_every=1000000000"])
main.load_plugins()
config, _ = main.resolve_config(args)
lane = lanes.Lanes(config)
agent = main.build_agent(config, lane.pipeline, lane.action_space.n, lane.observation_space)
run = training.Run(tempfile.mkdtemp())
start = time.perf_counter()
training.train(agent, lane, config, run)
wall = time.perf_counter() - start
env, pipeline = main.evaluation_env(config, None, False)
result = training.evaluate(agent, env, pipeline, config, 100, seed=10_000)
print(json.dumps({"steps_per_s": config.max_steps / wall, "wall": wall, "mean": result["mean"],
                  "std": result["std"]}))
"""

SB3 = r"""
import json, sys, time
import gymnasium as gym, numpy as np, torch
from stable_baselines3 import DQN
from stable_baselines3.common.evaluation import evaluate_policy
env_id, seed, zoo = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
steps = zoo.pop("n_timesteps")
model = DQN("MlpPolicy", gym.make(env_id), seed=seed, verbose=0,
            policy_kwargs={"net_arch": [256, 256]}, **zoo)
start = time.perf_counter()
model.learn(total_timesteps=steps)
wall = time.perf_counter() - start
mean, std = evaluate_policy(model, gym.make(env_id), n_eval_episodes=100, deterministic=True)
print(json.dumps({"steps_per_s": steps / wall, "wall": wall, "mean": float(mean),
                  "std": float(std), "torch": torch.__version__}))
"""


def zoo_block(preset_name):
    """The zoo's hyperparameters, read back from our preset (one source of truth)."""
    from config import PRESETS
    c = PRESETS[preset_name]
    fraction = (c.epsilon - c.epsilon_min) / (c.epsilon_decay * c.max_steps)
    return {"n_timesteps": c.max_steps, "learning_rate": c.learning_rate,
            "batch_size": c.batch_size, "buffer_size": c.memory_size,
            "learning_starts": c.learn_start, "gamma": c.discount_factor,
            "target_update_interval": c.target_update_every, "train_freq": c.train_every,
            "gradient_steps": c.gradient_steps, "exploration_fraction": round(fraction, 6),
            "exploration_final_eps": c.epsilon_min}


def ours(preset_name, seed):
    out = subprocess.run([sys.executable, "-c", OURS, str(ROOT), preset_name, str(seed)],
                         capture_output=True, text=True, cwd=ROOT)
    if out.returncode:
        sys.exit(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default="cartpole,mountain_car,assignment")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--no-sb3", action="store_true")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    python = None if args.no_sb3 else ensure_sb3()
    rows = []
    for name in args.envs.split(","):
        preset_name, sb3_env = CASES[name]
        runs = {"ours": [], "sb3": []}
        for repeat in range(args.repeats):
            runs["ours"].append(ours(preset_name, args.seed))
            if python and sb3_env:
                block = json.dumps(zoo_block(preset_name))
                runs["sb3"].append(run_sb3(python, SB3,
                                           sb3_env, args.seed, block))
            print(f"{name} repeat {repeat + 1}: " + json.dumps(
                {k: v[-1] for k, v in runs.items() if v}), flush=True)
        rows.append((name, preset_name, runs))
    print(f"\nseed {args.seed}, median of {args.repeats} ({os.cpu_count()} CPUs); "
          f"test: 100 episodes, epsilon 0")
    print(f"{'case':<14}{'loop':<24}{'steps/s':>9}{'wall s':>9}{'vs SB3':>9}   test of each repeat")
    for name, preset_name, runs in rows:
        base = statistics.median(r["steps_per_s"] for r in runs["sb3"]) if runs["sb3"] else None
        for loop, results in runs.items():
            if not results:
                continue
            rate = statistics.median(r["steps_per_s"] for r in results)
            wall = statistics.median(r["wall"] for r in results)
            test = " / ".join(f"{r['mean']:.1f} ± {r['std']:.1f}" for r in results)
            label = f"ours ({preset_name})" if loop == "ours" else "SB3 DQN"
            ratio = f"{rate / base:.2f}x" if base and loop == "ours" else ""
            print(f"{name:<14}{label:<24}{rate:>9.0f}{wall:>9.1f}{ratio:>9}   {test}")


if __name__ == "__main__":
    main()
