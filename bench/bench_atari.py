"""Full-loop speed on Ms. Pac-Man (acting + learning), ours beside Stable-Baselines3's DQN.

Both run the thesis's settings: ALE/MsPacman-v5 with frameskip 4 and no sticky actions
(MsPacmanDeterministic-v4), 84x84 grey, 4 frames, batch 32, a gradient step every 4 env steps
once 200 transitions are stored, memory 1024, RMSprop 0.00025, gamma 0.99, target sync every 500
training steps. Epsilon is held at 0.1 so both pay for a forward pass on 90 % of the steps (the
learning phase). Runs alternate, ours then SB3, `--repeats` times; medians and the ratio are
printed. SB3 lives in its own virtual environment (bench/.sb3-venv), never a project
dependency; it is created on first use.

    python bench/bench_atari.py --steps 3000 --repeats 3
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from sb3 import ensure_sb3, run_sb3  # noqa: E402

SB3_CODE = r"""
import json, sys, time
import gymnasium as gym, ale_py, numpy as np, torch
from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation
from stable_baselines3 import DQN
gym.register_envs(ale_py)
steps = int(sys.argv[1])
env = gym.make("ALE/MsPacman-v5", frameskip=1, repeat_action_probability=0.0)
env = FrameStackObservation(AtariPreprocessing(env, frame_skip=4, screen_size=84), 4)
model = DQN("CnnPolicy", env, learning_rate=0.00025, buffer_size=1024, learning_starts=200,
            batch_size=32, gamma=0.99, train_freq=4, gradient_steps=1,
            target_update_interval=2000, exploration_initial_eps=0.1,
            exploration_final_eps=0.1, seed=0, verbose=0,
            policy_kwargs={"normalize_images": True, "optimizer_class": torch.optim.RMSprop})
start = time.perf_counter()
model.learn(total_timesteps=steps)
wall = time.perf_counter() - start
buf = model.replay_buffer
arrays = [buf.observations, buf.actions, buf.rewards, buf.dones, buf.timeouts]
if getattr(buf, "next_observations", None) is not None:
    arrays.append(buf.next_observations)
print(json.dumps({"steps_per_s": steps / wall, "wall": wall,
                  "bytes_per_transition": sum(a.nbytes for a in arrays) / buf.buffer_size,
                  "torch": torch.__version__}))
"""


def ours(steps, precision):
    """One in-process run of the project's training loop; returns steps/s and bytes/transition."""
    code = f"""
import json, sys, time
sys.path.insert(0, {str(ROOT)!r})
import main, lanes, training
args = main.parse_args(["--steps", "{steps}", "--seed", "0", "--set", "epsilon=0.1",
                        "epsilon_min=0.1", "eval_every=0", "plot_every=0", "tensorboard=0",
                        "checkpoint_every=1000000000", "save_replay=0", "precision={precision}"])
config, _ = main.resolve_config(args)
lanes = lanes.Lanes(config)
agent = main.build_agent(config, lanes.pipeline, lanes.action_space.n)
import tempfile
run = training.Run(tempfile.mkdtemp())
start = time.perf_counter()
training.train(agent, lanes, config, run, steps={steps})
wall = time.perf_counter() - start
print(json.dumps({{"steps_per_s": {steps} / wall, "wall": wall,
                  "bytes_per_transition": agent.memory.nbytes / agent.memory.capacity}}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    if out.returncode:
        sys.exit(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def sb3(python, steps):
    return run_sb3(python, SB3_CODE, steps)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-sb3", action="store_true")
    parser.add_argument("--precisions", default="float32,mixed_bfloat16")
    args = parser.parse_args()
    python = None if args.no_sb3 else ensure_sb3()
    results = {p: [] for p in args.precisions.split(",")}
    results["sb3"] = []
    for repeat in range(args.repeats):
        for precision in args.precisions.split(","):
            results[precision].append(ours(args.steps, precision))
        if python:
            results["sb3"].append(sb3(python, args.steps))
        print(f"repeat {repeat + 1}: " + ", ".join(
            f"{k} {v[-1]['steps_per_s']:.1f}" for k, v in results.items() if v), flush=True)
    base = statistics.median(r["steps_per_s"] for r in results["sb3"]) if results["sb3"] else None
    print(f"\nMs. Pac-Man, thesis settings, {args.steps} steps, epsilon 0.1, "
          f"median of {args.repeats} ({os.cpu_count()} CPUs)")
    print(f"{'loop':<24}{'steps/s':>10}{'ratio vs SB3':>14}{'replay B/transition':>22}")
    for name, runs in results.items():
        if not runs:
            continue
        rate = statistics.median(r["steps_per_s"] for r in runs)
        label = "Stable-Baselines3 DQN" if name == "sb3" else f"ours ({name})"
        ratio = f"{rate / base:.2f}x" if base else "-"
        print(f"{label:<24}{rate:>10.1f}{ratio:>14}{runs[0]['bytes_per_transition']:>22,.0f}")


if __name__ == "__main__":
    main()
