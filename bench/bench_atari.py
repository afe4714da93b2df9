"""Full-loop speed on Ms. Pac-Man (acting + learning), ours beside Stable-Baselines3's DQN.

Both sides run the thesis's settings wherever SB3 allows them (`sb3_settings` says which):
ALE/MsPacman-v5 with frameskip 4 inside ALE and no sticky actions (MsPacmanDeterministic-v4),
ALE's grey screen resized to 84x84, 4 stacked frames, no no-op starts, rewards sign-clipped,
batch 32, a gradient step every 4 env steps once 200 transitions are stored, memory 1024,
RMSprop 0.00025 with Keras's constants (rho 0.9, eps 1e-7), no gradient clipping, gamma 0.99,
the target synced every 500 training steps (2,000 env steps). Epsilon is held at 0.1 so both
pay for a forward pass on 90 % of the steps (the learning phase). What SB3 does not let us set
(its Huber loss, its random actions before learning starts) is measured on our side and printed
with its cost.

Two timers for each side: the learning loop alone (SB3's `model.learn`; our `train`'s loop,
after the compiled functions are traced, before the final checkpoint and plots), and the whole
process as a user waits for it (start-up, imports, building, the loop, saving the model).
Runs alternate, `--repeats` times; medians and ratios are printed.

    python bench/bench_atari.py --steps 3000 --repeats 3
    python bench/bench_atari.py --steps 3000 --repeats 3 --train-every 1   # Atari-100k's regime
"""
import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from sb3 import ensure_sb3, timed_process  # noqa: E402

HELD_EPSILON = 0.1
OURS_SETTINGS = [f"epsilon={HELD_EPSILON}", f"epsilon_min={HELD_EPSILON}", "eval_every=0",
                 "plot_every=0", "tensorboard=0", "checkpoint_every=1000000000", "save_replay=0"]


def sb3_settings(train_every=None):
    """SB3 DQN's keyword arguments, from the thesis preset (learning every `train_every` env
    steps if given): what SB3 receives."""
    from keras_dqn.presets import preset
    c = preset("thesis").given(train_every=train_every)
    return {
        "learning_rate": c.learning_rate, "buffer_size": c.memory_size,
        "learning_starts": c.learn_start, "batch_size": c.batch_size,
        "gamma": c.discount_factor, "train_freq": c.train_every,
        "gradient_steps": -1 if c.gradient_steps is None else c.gradient_steps,
        "target_update_interval": c.target_update_every * c.train_every,  # SB3 counts env steps
        "exploration_initial_eps": HELD_EPSILON, "exploration_final_eps": HELD_EPSILON,
        "max_grad_norm": 1e30,  # the thesis clips no gradient (SB3's default is 10)
        "policy_kwargs": {"normalize_images": True, "optimizer_class": "RMSprop",
                          "optimizer_kwargs": {"alpha": 0.9, "eps": 1e-7}},  # Keras's RMSprop
        "clip_rewards": c.clip_rewards, "frame_stack": c.frame_stack, "frame_size": c.frame_size,
    }


SB3_CODE = r"""
import json, sys, tempfile, time
import gymnasium as gym, ale_py, numpy as np, torch, stable_baselines3
from gymnasium.wrappers import FrameStackObservation, ResizeObservation, TransformReward
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
gym.register_envs(ale_py)
steps, settings = int(sys.argv[1]), json.loads(sys.argv[2])
clip, stack, size = (settings.pop(k) for k in ("clip_rewards", "frame_stack", "frame_size"))
settings["policy_kwargs"]["optimizer_class"] = getattr(torch.optim,
                                                       settings["policy_kwargs"]["optimizer_class"])
# ALE frameskip 4, no sticky actions, ALE's own grey screen: the emulator work ours does
env = gym.make("ALE/MsPacman-v5", frameskip=4, repeat_action_probability=0.0, obs_type="grayscale")
env = ResizeObservation(env, (size, size))
if clip:
    env = TransformReward(env, lambda r: float(np.sign(r)))
env = FrameStackObservation(env, stack)
model = DQN("CnnPolicy", env, seed=0, verbose=0, **settings)
start = time.perf_counter()
model.learn(total_timesteps=steps)
loop = time.perf_counter() - start
model.save(tempfile.mkdtemp() + "/model")

def per_transition(buffer):
    arrays = [buffer.observations, buffer.actions, buffer.rewards, buffer.dones, buffer.timeouts]
    if getattr(buffer, "next_observations", None) is not None:
        arrays.append(buffer.next_observations)
    return sum(a.nbytes for a in arrays) / buffer.buffer_size

compact = ReplayBuffer(settings["buffer_size"], env.observation_space, env.action_space,
                       optimize_memory_usage=True, handle_timeout_termination=False)
print(json.dumps({"loop": loop, "bytes": per_transition(model.replay_buffer),
                  "bytes_optimized": per_transition(compact), "torch": torch.__version__,
                  "sb3": stable_baselines3.__version__}))
"""

FORWARD_CODE = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from keras_dqn import building
from keras_dqn.presets import preset
from keras_dqn.plugin import CORE
from keras_dqn.preprocessing import FramePipeline
config = preset("thesis").replace(seed=0)
pipeline = FramePipeline(None, 4, (84, 84), np.uint8)
agent = building.build_agent(CORE, config, pipeline, 9)
state = np.zeros((4, 84, 84), np.uint8)
for _ in range(20):
    agent.max_q(state)
start = time.perf_counter()
for _ in range(500):
    agent.max_q(state)
print(json.dumps({"forward": (time.perf_counter() - start) / 500}))
"""


def ours(steps, extra, train_every):
    """`python main.py` as a user runs it, the thesis preset with the bench's settings."""
    with tempfile.TemporaryDirectory() as folder:
        summary, whole = timed_process(
            [sys.executable, str(ROOT / "main.py"), "--steps", str(steps), "--seed", "0",
             "--run-dir", folder + "/run", "--json", "--set", *OURS_SETTINGS,
             f"train_every={train_every}", *extra])
    return {"loop": summary["loop_seconds"], "whole": whole,
            "bytes": summary["replay_bytes_per_transition"]}


def sb3(python, steps, train_every):
    result, whole = timed_process([str(python), "-c", SB3_CODE, str(steps),
                                   json.dumps(sb3_settings(train_every))])
    return {**result, "whole": whole}


VARIANTS = {  # name: extra --set values
    "ours, float32": [],
    "ours, float32, Eigen kernels (before cpu_kernels=auto)": ["cpu_kernels=eigen"],
    "ours, precision=auto": ["precision=auto"],
    "ours, precision=auto, learner thread": ["precision=auto", "learner_thread=1"],
    "ours, float32, Huber loss (SB3's)": ["loss=huber"],
}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-sb3", action="store_true")
    parser.add_argument("--variants", help="names of ours to run, separated by ; (all by default)")
    parser.add_argument("--train-every", type=int, default=4,
                        help="env steps per gradient step on both sides (1: the Atari-100k regime)")
    args = parser.parse_args()
    python = None if args.no_sb3 else ensure_sb3()
    chosen = args.variants.split(";") if args.variants else list(VARIANTS)
    results = {name: [] for name in [*chosen, "sb3"]}
    for repeat in range(args.repeats):
        for name in chosen:
            extra = VARIANTS[name]
            results[name].append(ours(args.steps, extra, args.train_every))
        if python:
            results["sb3"].append(sb3(python, args.steps, args.train_every))
        print(f"repeat {repeat + 1}: " + json.dumps({k: v[-1] for k, v in results.items() if v}),
              flush=True)
    forward = timed_process([sys.executable, "-c", FORWARD_CODE, str(ROOT)])[0]["forward"]

    def median(name, key):
        return statistics.median(r[key] for r in results[name]) if results[name] else None
    base_loop, base_whole = median("sb3", "loop"), median("sb3", "whole")
    print(f"\nMs. Pac-Man, thesis settings, a gradient step every {args.train_every} env steps, "
          f"{args.steps} env steps, epsilon {HELD_EPSILON}, median of {args.repeats} "
          f"({os.cpu_count()} CPUs)")
    print("| loop | learning loop steps/s | vs SB3 | whole process (s) | vs SB3 |")
    print("|---|---|---|---|---|")
    for name in results:
        if not results[name]:
            continue
        loop, whole = median(name, "loop"), median(name, "whole")
        label = "Stable-Baselines3 DQN" if name == "sb3" else name
        ratios = ((f"{base_loop / loop:.2f}x", f"{base_whole / whole:.2f}x") if base_loop
                  else ("-", "-"))
        print(f"| {label} | {args.steps / loop:.1f} | {ratios[0]} | {whole:.1f} | {ratios[1]} |")
    ours_bytes = results[chosen[0]][0]["bytes"]
    print(f"\nreplay bytes per transition: ours {ours_bytes:,.0f}", end="")
    if results["sb3"]:
        sb3_bytes, optimized = results["sb3"][0]["bytes"], results["sb3"][0]["bytes_optimized"]
        print(f"; SB3 default {sb3_bytes:,.0f} ({sb3_bytes / ours_bytes:.1f}x ours); SB3 "
              f"optimize_memory_usage=True {optimized:,.0f} ({optimized / ours_bytes:.1f}x ours)")
    print("\nwhat still differs, and its cost (measured on our side):")
    huber_name, mse = "ours, float32, Huber loss (SB3's)", median(chosen[0], "loop")
    if huber_name in chosen and "ours, float32" in chosen:
        huber, plain = median(huber_name, "loop"), median("ours, float32", "loop")
        print(f"- loss: SB3 always uses Huber, the thesis MSE: our loop with Huber takes "
              f"{100 * (huber / plain - 1):+.1f} % of the MSE loop's time")
    learn_start = sb3_settings()["learning_starts"]
    cost = learn_start * (1 - HELD_EPSILON) * forward
    print(f"- SB3 acts at random for its first {learn_start} steps; ours pays a forward pass on "
          f"{1 - HELD_EPSILON:.0%} of them: {learn_start * (1 - HELD_EPSILON):.0f} x "
          f"{1e3 * forward:.2f} ms = {cost:.2f} s of our loop ({100 * cost / mse:.1f} %)")
    print("- frames: ours crops Ms. Pac-Man's score bar before a PIL bilinear resize; SB3 resizes "
          "the whole grey screen with OpenCV (INTER_AREA)")


if __name__ == "__main__":
    main()
