"""Train, resume, evaluate and plot a Deep Q-Network agent (the thesis's main.py).

    python main.py                                  # the thesis's run on Ms. Pac-Man
    python main.py --steps 2000                     # 2,000 env steps, then checkpoint
    python main.py --load checkpoints/RUN/checkpoint.h5 --steps 1000   # continue it
    python main.py --load checkpoints/RUN/checkpoint.h5 --evaluate 10  # test it
    python main.py plot checkpoints/RUN             # redraw the plots from log.csv
    python main.py plot RUN_A RUN_B RUN_C --out seeds.png   # mean and spread of several runs

Every user mistake is one line on stderr and exit code 2; it is detected before TensorFlow is
imported wherever possible.
"""
import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from config import apply_overrides, preset, validate
from errors import TrainingError, UserError
from preprocessing import preprocess, shift  # noqa: F401  (the thesis's names live here too)

ARCHITECTURE = ("network", "hidden_units", "dueling", "frame_stack", "frame_size", "optimizer")


def parse_args(argv, prog="main.py", epilog=None):
    parser = argparse.ArgumentParser(
        prog=prog, description="Deep Q-Network training on Gymnasium environments.",
        epilog=epilog or "Subcommand: `main.py plot RUN_DIR` redraws a run's plots.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", help="Gymnasium id (default: the preset's, the thesis's "
                                      "MsPacmanDeterministic-v4)")
    parser.add_argument("--config", help="preset: thesis (default), nature, cartpole, car_racing")
    parser.add_argument("--steps", type=int, default=0, help="N more env steps in this run")
    parser.add_argument("--episodes", type=int, default=0, help="N more episodes in this run")
    parser.add_argument("--seed", type=int, help="seed for networks, env and exploration")
    parser.add_argument("--run-dir", help="run folder (default checkpoints/<env>-<time>, or the "
                                          "checkpoint's folder with --load)")
    parser.add_argument("--load", help="checkpoint .h5 to resume (or to evaluate)")
    parser.add_argument("--evaluate", type=int, default=0, metavar="N",
                        help="play N test episodes with --load's checkpoint and exit")
    parser.add_argument("--json", action="store_true", help="last stdout line: a JSON summary")
    parser.add_argument("--video", action="store_true", help="record evaluation episodes (mp4)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="change settings, e.g. --set learning_rate=0.001 epochs=100")

    def error(message):  # argparse's own errors: one line, exit 2
        raise UserError(f"{message} (see {prog} --help)")
    parser.error = error
    args = parser.parse_args(argv)
    for name in ("steps", "episodes", "evaluate"):
        if getattr(args, name) < 0:
            raise UserError(f"--{name} {getattr(args, name)}: must not be negative")
    if args.steps and args.episodes:
        raise UserError("give --steps or --episodes, not both")
    if args.evaluate and not args.load:
        raise UserError("--evaluate needs --load PATH: the checkpoint to test")
    return args


def resolve_config(args):
    """(config, checkpoint metadata or None) from the preset or the checkpoint, then --set."""
    meta = None
    if args.load:
        import checkpoint
        if args.config:
            raise UserError("--config cannot be combined with --load: the checkpoint's settings "
                            "are used (change them with --set)")
        meta, config = checkpoint.inspect(args.load)
        changed = {item.partition("=")[0] for item in args.set} & set(ARCHITECTURE)
        if changed:
            raise UserError(f"--set {', '.join(sorted(changed))}: cannot change the network of "
                            f"a checkpoint; start a new run instead")
    else:
        config = preset(args.config or "thesis")
    if args.env is not None:
        config = config.replace(env_id=args.env)
    if args.seed is not None:
        config = config.replace(seed=args.seed)
    config = apply_overrides(config, args.set)
    if config.seed < 0:
        config = config.replace(seed=int.from_bytes(os.urandom(3), "little"))
    return validate(config), meta


def writable_run_dir(args, config):
    if args.run_dir:
        run_dir = Path(args.run_dir)
    elif args.load:
        run_dir = Path(args.load).parent
    else:
        slug = config.env_id.replace("/", "_")
        run_dir = Path("checkpoints") / f"{slug}-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=run_dir):
            pass
    except OSError as error:
        raise UserError(f"run folder {run_dir} is not writable ({error.strerror}); "
                        f"choose another with --run-dir") from None
    return run_dir


def available_memory():
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")


def replay_bytes(config, pipeline):
    frame = pipeline.frame_dtype.itemsize
    for size in pipeline.frame_shape:
        frame *= size
    return config.memory_size * (frame + 4 + 4 + 3)  # frame, action, reward, 3 flags


def check_memory(config, pipeline):
    needed, free = replay_bytes(config, pipeline), available_memory()
    per = needed / config.memory_size
    print(f"replay memory: {config.memory_size:,} transitions, {needed / 1e9:.3g} GB "
          f"({per:,.0f} bytes each)", flush=True)
    if needed > free:
        raise UserError(f"replay memory needs {needed / 1e9:.2f} GB but only {free / 1e9:.2f} GB "
                        f"is free; lower memory_size (--set memory_size=...)")


def quiet_tensorflow():
    """Import TensorFlow without its start-up banner: TF_CPP_MIN_LOG_LEVEL set from inside the
    process does not silence it, so stderr is closed for the import alone."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    import logging
    logging.getLogger("absl").setLevel(logging.ERROR)
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 2)
    try:
        import keras  # noqa: F401
        import tensorflow as tf
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)
    tf.get_logger().setLevel("ERROR")


def check_video():
    try:
        import moviepy  # noqa: F401
    except ImportError:
        raise UserError("--video needs moviepy: pip install -e \".[video]\"") from None


def video_env(env, folder):
    from gymnasium.wrappers import RecordVideo
    return RecordVideo(env, str(folder), episode_trigger=lambda episode: True,
                       disable_logger=True)


def observation_bounds(config, observation_space):
    """The env's observation box for normalize_inputs (None when the setting is off)."""
    if not config.normalize_inputs:
        return None
    import numpy as np
    low, high = (np.asarray(getattr(observation_space, name, np.inf), dtype=np.float64)
                 for name in ("low", "high"))
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise UserError(f"normalize_inputs: {config.env_id}'s observations have no finite "
                        f"bounds to scale by; set normalize_inputs=0")
    return low, high


def build_agent(config, pipeline, total_action, observation_space=None):
    quiet_tensorflow()
    import keras
    import tensorflow as tf
    from agent import Agent
    keras.utils.set_random_seed(config.seed)
    if config.deterministic:
        tf.config.experimental.enable_op_determinism()
    return Agent(total_action, learning_rate=config.learning_rate,
                 input_dimension=pipeline.state_shape, batch_size=config.batch_size,
                 discount_factor=config.discount_factor, memory_size=config.memory_size,
                 epsilon=config.epsilon, epsilon_decay=config.epsilon_decay, config=config,
                 frame_dtype=pipeline.frame_dtype, seed=config.seed,
                 observation_bounds=observation_bounds(config, observation_space))


def load_plugins():
    """Packages that add presets and hooks to the core (TensorFlow-free imports)."""
    import car_racing  # noqa: F401


def restored_agent(args, config, meta, pipeline, total_action, evaluate_only,
                   observation_space=None):
    """The agent, with --load's checkpoint restored into it when one is given."""
    agent = build_agent(config, pipeline, total_action, observation_space)
    if meta is not None:
        import checkpoint
        replay_note = checkpoint.restore(args.load, agent, meta, with_replay=not evaluate_only)
        print(f"resumed {args.load}: step {agent.step_count:,}, training # "
              f"{agent.training_count:,}, epsilon {agent.epsilon:.4f}"
              + (f"; {replay_note}" if replay_note else ""), flush=True)
    return agent


def evaluation_env(config, run_dir, video):
    import environment
    env, pipeline = environment.make_env(config, render_mode="rgb_array" if video else None,
                                         for_eval=True)
    return (video_env(env, run_dir / "videos") if video else env), pipeline


def evaluate_checkpoint(args, episodes):
    """--load's checkpoint played for `episodes` test episodes: (result dict, config)."""
    import environment
    config, meta = resolve_config(args)
    if args.video:
        check_video()
    run_dir = writable_run_dir(args, config) if args.video else None
    env, pipeline = evaluation_env(config, run_dir, args.video)
    total_action = int(env.action_space.n)
    import checkpoint
    checkpoint.check_fits(args.load, meta, pipeline.state_shape, total_action, config.env_id)
    note = environment.describe(config)
    if note:
        print(note, flush=True)
    agent = restored_agent(args, config, meta, pipeline, total_action, evaluate_only=True,
                           observation_space=env.observation_space)
    import training
    stop = training.StopFlag().install()
    result = training.evaluate(agent, env, pipeline, config, episodes, stop=stop,
                               seed=config.seed + 1)
    env.close()
    return result, config


def run(args):
    load_plugins()
    if args.evaluate:
        result, _ = evaluate_checkpoint(args, args.evaluate)
        print(f"{result['episodes']} test episodes: {result['mean']:.1f} ± {result['std']:.1f} "
              f"(max {result['max']:g}, min {result['min']:g})")
        if args.json:
            print(json.dumps(result))
        return 0
    import environment
    import lanes as lanes_module
    config, meta = resolve_config(args)
    if args.video:
        check_video()
    note = environment.describe(config)
    run_dir = writable_run_dir(args, config)
    empty_before = not any(run_dir.iterdir())
    try:
        lanes = lanes_module.Lanes(config)
        pipeline, total_action = lanes.pipeline, int(lanes.action_space.n)
        if meta is not None:
            import checkpoint
            checkpoint.check_fits(args.load, meta, pipeline.state_shape, total_action,
                                  config.env_id)
        if note:
            print(note, flush=True)
        check_memory(config, pipeline)
    except UserError:
        if empty_before and not any(run_dir.iterdir()):
            run_dir.rmdir()  # a refused start leaves no empty run folder behind
        raise
    agent = restored_agent(args, config, meta, pipeline, total_action, evaluate_only=False,
                           observation_space=lanes.observation_space)
    import training
    stop = training.StopFlag().install()
    eval_env = evaluation_env(config, run_dir, args.video) if config.eval_every else None
    print(f"run folder: {run_dir}  (env {config.env_id}, seed {config.seed}, "
          f"{config.num_envs} env{'s' if config.num_envs > 1 else ''})", flush=True)
    run_state = meta if meta is not None else {}
    resume = None
    if meta is not None:
        import checkpoint
        resume = checkpoint.read_episode(args.load)
    try:
        summary = training.train(agent, lanes, config, training.Run(run_dir, run_state),
                                 steps=args.steps, episodes=args.episodes, eval_env=eval_env,
                                 stop=stop, seed=config.seed + agent.step_count, resume=resume)
    finally:
        lanes.close()
    print(f"checkpoint: {summary['checkpoint']} (step {summary['steps']:,}, "
          f"{summary['episodes']} episodes)", flush=True)
    if (config.final_eval_episodes and not summary["interrupted"]
            and (not config.max_steps or agent.step_count >= config.max_steps)):
        test_env = eval_env or evaluation_env(config, run_dir, False)
        summary["final_eval"] = final_evaluation(agent, config, test_env, summary, stop)
        test_env[0].close()
    if args.json:
        print(json.dumps(summary))
    return 0


def final_evaluation(agent, config, eval_env, summary, stop):
    """The budget is spent: test for final_eval_episodes (with the best evaluation's weights
    when final_eval_best, the assignment's best_weights) and say whether the env is solved."""
    import gymnasium
    import training
    source = "the final weights"
    best = summary.get("best_path")
    if config.final_eval_best and best and Path(best).exists():
        import checkpoint
        import keras
        checkpoint.inspect(best)  # complete and undamaged, or a one-line error
        agent.networks.set_weights(
            keras.models.load_model(best, compile=False, safe_mode=True).get_weights())
        source = f"the best weights ({Path(best).name})"
    env, pipeline = eval_env
    result = training.evaluate(agent, env, pipeline, config, config.final_eval_episodes,
                               stop=stop, seed=config.seed + 10_000)
    threshold = gymnasium.spec(config.env_id).reward_threshold
    verdict = ""
    if threshold is not None:
        result["solved"] = result["mean"] >= threshold
        verdict = (f": solved (threshold {threshold:g})" if result["solved"]
                   else f": not solved (threshold {threshold:g})")
    print(f"Final evaluation with {source}: {result['mean']:.1f} ± {result['std']:.1f} over "
          f"{result['episodes']} episodes{verdict}", flush=True)
    return result


def plot_command(argv):
    """`plot RUN` redraws a run's plots; `plot RUN RUN ... [--out F]` draws several runs (seeds
    of one preset) as their mean and spread."""
    out = None
    if "--out" in argv:
        at = argv.index("--out")
        if at + 1 >= len(argv):
            raise UserError("plot --out needs a file name, e.g. --out seeds.png")
        out, argv = argv[at + 1], argv[:at] + argv[at + 2:]
    if not argv:
        raise UserError("usage: python main.py plot RUN_DIR [RUN_DIR ...] [--out FILE]")
    for run in argv:
        if not (Path(run) / "log.csv").exists():
            raise UserError(f"{run}: no log.csv there; give a run folder made by main.py")
    import plotting
    if len(argv) == 1 and out is None:
        for path in plotting.plot_run(Path(argv[0])):
            print(path)
    else:
        print(plotting.seeds_figure(argv, out or "seeds.png"))
    return 0


def guarded(command, interrupted="stopped without a checkpoint (second interrupt)"):
    """Run `command()`: a user mistake is one line on stderr and exit 2, a TrainingError exit 1,
    an interrupt that reaches here the `interrupted` line and exit 130."""
    try:
        return command()
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(interrupted, file=sys.stderr)
        return 130
    except TrainingError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1


def main(argv=None, prog="main.py", epilog=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "plot":
        return guarded(lambda: plot_command(argv[1:]), "plot stopped (interrupted)")
    return guarded(lambda: run(parse_args(argv, prog, epilog)))


if __name__ == "__main__":
    sys.exit(main())
