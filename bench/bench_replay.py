"""What prioritized replay costs per gradient step: a preset's agent with a full replay memory
(random transitions), `agent.learn(1)` then `agent.wait()` timed with replay=uniform and with
replay=prioritized, the two alternating round by round; and the replay's own share, the draw
(`sample` against `sample_prioritized` + `update_priorities`) timed alone. Medians of the
rounds, milliseconds per gradient step.

    python bench/bench_replay.py --presets lunar_lander_zoo atari100k --rounds 5
"""
import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def filled_agent(preset_name, replay):
    import numpy as np
    import cli
    from agent import Agent
    from config import preset
    cli.quiet_tensorflow()
    config = preset(preset_name).replace(replay=replay, seed=0, max_steps=100_000,
                                         learner_thread=False)
    atari = config.network != "mlp"
    shape = (config.frame_size, config.frame_size) if atari else (8,)
    dtype = np.uint8 if atari else np.float32
    agent = Agent(4 if not atari else 9, input_dimension=config.input_dims if atari else shape,
                  config=config, frame_dtype=dtype)
    rng = np.random.default_rng(0)
    frames = (rng.integers(0, 256, (64, *shape), dtype=np.uint8) if atari
              else rng.normal(size=(64, *shape)).astype(np.float32))
    memory = agent.memory
    memory.start_episode(frames[0])
    for i in range(config.memory_size):
        memory.add(int(rng.integers(4)), float(rng.normal()), frames[i % 64], terminal=False,
                   episode_end=i % 1000 == 999)
        if i % 1000 == 999:
            memory.start_episode(frames[(i + 1) % 64])
    return agent


def per_step_ms(fn, calls):
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls * 1e3


def draw(agent):
    memory, size = agent.memory, agent.config.batch_size
    if agent.prioritized:
        _, _, ticket = memory.sample_prioritized(size, agent.priority_beta())
        memory.update_priorities(ticket, agent.rng.normal(size=size))
    else:
        memory.sample(size)


def learn(agent):
    agent.learn(1)
    agent.wait()


def bench(preset_name, rounds, calls):
    agents = {replay: filled_agent(preset_name, replay) for replay in ("uniform", "prioritized")}
    for agent in agents.values():
        for _ in range(5):
            learn(agent)  # traced and warm
    times = {(replay, part): [] for replay in agents for part in ("learn", "draw")}
    for _ in range(rounds):
        for replay, agent in agents.items():
            times[(replay, "learn")].append(per_step_ms(lambda: learn(agent), calls))
            times[(replay, "draw")].append(per_step_ms(lambda: draw(agent), calls * 4))
    medians = {f"{replay}_{part}_ms": statistics.median(values)
               for (replay, part), values in times.items()}
    agent = agents["prioritized"]
    return {"preset": preset_name, "batch_size": agent.config.batch_size,
            "memory_size": agent.config.memory_size, "rounds": rounds, **medians,
            "learn_ratio": medians["prioritized_learn_ms"] / medians["uniform_learn_ms"],
            "tree_bytes": agent.memory.tree.nbytes,
            "replay_bytes": {r: a.memory.nbytes for r, a in agents.items()}}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["lunar_lander_zoo", "atari100k"])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--calls", type=int, default=50, help="gradient steps a round")
    args = parser.parse_args(argv)
    for name in args.presets:
        result = bench(name, args.rounds, args.calls)
        print(f"{name}: a gradient step (batch {result['batch_size']}, memory "
              f"{result['memory_size']:,}) {result['uniform_learn_ms']:.2f} ms uniform, "
              f"{result['prioritized_learn_ms']:.2f} ms prioritized "
              f"({result['learn_ratio']:.2f}x); the draw alone "
              f"{result['uniform_draw_ms']:.3f} ms against {result['prioritized_draw_ms']:.3f} "
              f"ms (sample + priority update); the tree {result['tree_bytes'] / 1e6:.1f} MB",
              flush=True)
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
