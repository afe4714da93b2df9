"""What prioritized replay costs: a preset's agent with a full replay memory (random
transitions) runs the preset's learning cycle, `train_every` transitions stored and then
`learn(gradient_steps_each)` with its wait, timed with replay=uniform and with
replay=prioritized, the two alternating round by round; and the replay's own share, one
minibatch's draw (`sample` against `sample_prioritized` + `update_priorities`) timed alone.
Medians of the rounds, in milliseconds per env step (the cycle) and per minibatch (the draw).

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


def filled_agent(preset_name, replay, memory_size=None):
    import numpy as np
    from keras_dqn import building
    from keras_dqn import environment
    from keras_dqn.agent import Agent
    from keras_dqn.presets import preset
    building.quiet_tensorflow()
    config = preset(preset_name).replace(replay=replay, seed=0, max_steps=100_000,
                                         learner_thread=False)
    if memory_size:
        config = config.replace(memory_size=memory_size, learn_start=0)
    env, pipeline = environment.make_gym_env(config)  # the preset's own shapes and bounds
    space = env.observation_space
    bounds = (space.low, space.high) if config.normalize_inputs else None
    agent = Agent(env.action_space.n, input_dimension=pipeline.state_shape, config=config,
                  frame_dtype=pipeline.frame_dtype, observation_bounds=bounds)
    env.close()
    atari = config.network != "mlp"
    shape = (config.frame_size, config.frame_size) if atari else space.shape
    rng = np.random.default_rng(0)
    frames = (rng.integers(0, 256, (64, *shape), dtype=np.uint8) if atari
              else rng.normal(size=(64, *shape)).astype(np.float32))
    memory = agent.memory
    memory.start_episode(frames[0])
    for i in range(config.memory_size):
        store(agent, frames[i % 64], i)
    return agent, frames


def store(agent, frame, i):
    """One transition; every 1,000th ends its episode."""
    memory = agent.memory
    memory.add(i % agent.total_action, 0.5, frame, terminal=False, episode_end=i % 1000 == 999)
    if i % 1000 == 999:
        memory.start_episode(frame)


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


def cycle(agent, frames):
    """The preset's learning cycle: train_every env steps stored, then their gradient steps."""
    config = agent.config
    for i in range(config.train_every):
        store(agent, frames[i % 64], agent.step_count + i)
    agent.step_count += config.train_every
    agent.learn(config.gradient_steps_each)
    agent.wait()


def bench(preset_name, rounds, calls, memory_size=None):
    agents = {replay: filled_agent(preset_name, replay, memory_size)
              for replay in ("uniform", "prioritized")}
    for agent, frames in agents.values():
        for _ in range(5):
            cycle(agent, frames)  # traced and warm
    times = {(replay, part): [] for replay in agents for part in ("cycle", "draw")}
    for _ in range(rounds):
        for replay, (agent, frames) in agents.items():
            every = agent.config.train_every
            times[(replay, "cycle")].append(
                per_step_ms(lambda: cycle(agent, frames), calls) / every)
            times[(replay, "draw")].append(per_step_ms(lambda: draw(agent), calls * 4))
    medians = {f"{replay}_{part}_ms": statistics.median(values)
               for (replay, part), values in times.items()}
    agent = agents["prioritized"][0]
    return {"preset": preset_name, "batch_size": agent.config.batch_size,
            "train_every": agent.config.train_every,
            "gradient_steps": agent.config.gradient_steps_each,
            "memory_size": agent.config.memory_size, "rounds": rounds, **medians,
            "cycle_ratio": medians["prioritized_cycle_ms"] / medians["uniform_cycle_ms"],
            "tree_bytes": agent.memory.tree.nbytes,
            "replay_bytes": {r: a.memory.nbytes for r, (a, _) in agents.items()}}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["lunar_lander_zoo", "atari100k"])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--calls", type=int, default=20, help="learning cycles a round")
    args = parser.parse_args(argv)
    for name in args.presets:
        result = bench(name, args.rounds, args.calls)
        print(f"{name}: an env step of its learning cycle ({result['train_every']} stored, "
              f"{result['gradient_steps']} x batch {result['batch_size']}, memory "
              f"{result['memory_size']:,}) {result['uniform_cycle_ms']:.3f} ms uniform, "
              f"{result['prioritized_cycle_ms']:.3f} ms prioritized "
              f"({result['cycle_ratio']:.2f}x); one minibatch's draw alone "
              f"{result['uniform_draw_ms']:.3f} ms against {result['prioritized_draw_ms']:.3f} "
              f"ms (sample + priority update); the tree {result['tree_bytes'] / 1e6:.1f} MB",
              flush=True)
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
