"""The command line: train, resume, evaluate and plot, for the core and any plug-in handed in.

`main(argv, plugins)` is what `python main.py` and `python -m car_racing` run; `plugins` maps a
plug-in's name to its `Plugin` (or to a function giving one, so a package is imported only when
named). Every user mistake is one line on stderr and exit code 2; it is detected before
TensorFlow is imported wherever possible.
"""
import argparse
import contextlib
import json
import os
import signal
import sys
from pathlib import Path

from keras_dqn import building
from keras_dqn import callbacks
from keras_dqn import checkpoint
from keras_dqn import environment
from keras_dqn import evaluation
from keras_dqn import plotting
from keras_dqn import plugin as plugin_module
from keras_dqn import training
from keras_dqn import video
from keras_dqn.config import VERSION
from keras_dqn.overrides import apply_overrides, show
from keras_dqn.errors import SecondInterrupt, Terminated, TrainingError, UserError, stop_on_sigterm
from keras_dqn.vector_env import VectorEnv
from keras_dqn.run_folder import Run, check_run_dir, run_dir_of, sole_writer, writable_run_dir

STOPPED = 130  # exit code of a test that a signal cut short: its figures are not a result


def parse_args(argv, prog="main.py", epilog=None, plugins=None, default_preset="thesis"):
    subcommands = (f"Subcommands: `{prog} plot RUN_DIR` redraws a run's plots; `{prog} sweep "
                   f"--help`: many configurations and seeds on Ray Tune.")
    presets = plugin_module.presets_help(plugins or {}) if {"-h", "--help"} & set(argv) else ""
    parser = argparse.ArgumentParser(
        prog=prog, description="Deep Q-Network training on Gymnasium environments.",
        epilog=f"presets (--config NAME; --config NAME --show lists its settings):\n{presets}"
               f"\n\n{epilog or subcommands}",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"keras-dqn {VERSION}")
    parser.add_argument("--env", help="Gymnasium id (default: the preset's, the thesis's "
                                      "MsPacmanDeterministic-v4)")
    parser.add_argument("--config", help=f"preset (default {default_preset}; listed below)")
    parser.add_argument("--show", action="store_true",
                        help="print every setting of the preset (after --env, --seed, --set) "
                             "with its value and meaning, and exit")
    parser.add_argument("--steps", type=int, default=0, help="N more env steps in this run")
    parser.add_argument("--episodes", type=int, default=0, help="N more episodes in this run")
    parser.add_argument("--seed", type=int, help="seed for networks, env and exploration")
    parser.add_argument("--run-dir", help="run folder (default checkpoints/<env>-<time>, or the "
                                          "checkpoint's folder with --load)")
    parser.add_argument("--load", help="checkpoint .h5 to resume (or to evaluate)")
    parser.add_argument("--evaluate", type=int, metavar="N",
                        help="play N test episodes with --load's checkpoint and exit")
    parser.add_argument("--json", action="store_true", help="last stdout line: a JSON summary")
    parser.add_argument("--video", action="store_true", help="record games as mp4: evaluations, the test, and every video_every-th training game")
    parser.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                        help="change settings, e.g. --set learning_rate=0.001 epochs=100")

    def error(message):  # argparse's own errors: one line, exit 2
        raise UserError(f"{message} (see {prog} --help)")
    parser.error = error
    args = parser.parse_args(argv)
    for name in ("steps", "episodes"):
        if getattr(args, name) < 0:
            raise UserError(f"--{name} {getattr(args, name)}: must not be negative")
    if args.evaluate is not None and args.evaluate < 1:
        raise UserError(f"--evaluate {args.evaluate}: the test episodes to play, at least 1")
    if args.steps and args.episodes:
        raise UserError("give --steps or --episodes, not both")
    if args.evaluate is not None and not args.load:
        raise UserError("--evaluate needs --load PATH: the checkpoint to test")
    return args


def resolve_config(args, plugins, default_preset="thesis"):
    """(plug-in, config, checkpoint metadata or None) from the preset or the checkpoint, then
    --env, --seed and --set; a seed left unset is drawn here and recorded."""
    meta = None
    if args.load:
        if args.config:
            raise UserError("--config cannot be combined with --load: the checkpoint's settings "
                            "are used (change them with --set)")
        meta, saved = checkpoint.inspect(args.load, plugins)
        plugin, config = plugin_module.find(saved.PLUGIN, plugins), saved
    else:
        plugin, config = plugin_module.find_preset(args.config or default_preset, plugins)
    if args.env is not None:
        config = config.replace(env_id=args.env)
    if args.seed is not None:
        config = config.replace(seed=args.seed)
    config = apply_overrides(config, args.set)
    if meta is not None:
        changed = [name for name in config.fixed_on_load()
                   if getattr(config, name) != getattr(saved, name)]
        if changed:
            raise UserError(f"--set {', '.join(changed)}: changes what the checkpoint's network "
                            f"computes; keep the checkpoint's value or start a new run")
    if config.seed is None:
        config = config.replace(seed=int.from_bytes(os.urandom(3), "little"))
    return plugin, config.validate(), meta


def check_video(args, config=None):
    if not args.video:
        return
    video.check_available()
    if config is not None and not (config.eval_every or config.final_eval_episodes or
                                   config.video_every):
        raise UserError("--video records training games (video_every), evaluations and the "
                        "final test, and this run has none of them; set video_every=N, "
                        "eval_every=N or final_eval_episodes=N")


def print_note(config):
    """The log line about an aliased env id, if any (an unknown id is refused here)."""
    note = environment.describe(config)
    if note:
        print(note, flush=True)


def evaluate_checkpoint(args, episodes, plugins, default_preset="thesis"):
    """--load's checkpoint played for `episodes` test episodes: (result dict, config)."""
    plugin, config, meta = resolve_config(args, plugins, default_preset)
    check_video(args)
    run_dir = writable_run_dir(config, args.run_dir, args.load) if args.video else None
    print_note(config)
    env, pipeline = evaluation.evaluation_env(plugin, config, run_dir, args.video, prefix="test")
    try:
        agent = building.prepared_agent(args.load, plugin, config, meta, env, pipeline,
                                        training=False)
        stop = training.StopFlag("stopping the test (nothing to save)").install()
        protocol = evaluation.protocol(config, env, episodes)
        print(f"protocol: {protocol}", flush=True)
        result = evaluation.evaluate(agent, env, pipeline, episodes, stop=stop,
                                     seed=config.seed + 1)
        result["protocol"] = protocol
    finally:
        env.close()  # writes the last recorded episode
    return result, config


def evaluate_command(args, plugins, default_preset):
    result, _ = evaluate_checkpoint(args, args.evaluate, plugins, default_preset)
    print(evaluation.describe(result))
    if args.json:
        print(json.dumps(result))
    return 0 if result["complete"] else STOPPED


def run(args, plugins, default_preset="thesis"):
    """Train (fresh or resumed) as the arguments say, then the final test when it is due."""
    if args.evaluate is not None:
        return evaluate_command(args, plugins, default_preset)
    if args.show:
        return show_command(args, plugins, default_preset)
    named = args.run_dir or (args.load and Path(args.load).parent)
    if named and not args.run_dir and not Path(named).is_dir():
        named = None  # no such checkpoint: resolve_config says so, and no folder is made
    with contextlib.ExitStack() as held:
        if named:  # held before the checkpoint is read or the folder checked: no other writer
            held.enter_context(sole_writer(named))
        plugin, config, meta = resolve_config(args, plugins, default_preset)
        check_video(args, config)
        print_note(config)
        run_dir = run_dir_of(config, args.run_dir, args.load)
        if not named:
            held.enter_context(sole_writer(run_dir))
        check_run_dir(run_dir, args.load)
        return train_in(run_dir, args, plugin, config, meta)


def train_in(run_dir, args, plugin, config, meta):
    """The training run in `run_dir` (this process its one writer), then its final test."""
    envs = VectorEnv(config, plugin.make_env, training_video(args, config, run_dir, meta))
    try:
        agent = building.prepared_agent(args.load, plugin, config, meta, envs, envs.pipeline)
    except BaseException:  # a refusal (or Ctrl-C) before training: the env workers end too
        envs.close()
        raise
    stop = training.StopFlag().install()
    print(f"run folder: {run_dir}  (env {config.env_id}, seed {config.seed}, "
          f"{config.num_envs} env{'s' if config.num_envs > 1 else ''}, "
          f"{agent.networks.precision}, {agent.networks.cpu_kernels} CPU kernels)", flush=True)
    eval_env = (evaluation.evaluation_env(plugin, config, run_dir, args.video)
                if config.eval_every else None)
    try:
        standard = run_callbacks(args, config, eval_env, plugin.plots, run_dir)
        summary = training.train(
            agent, envs, config, Run(run_dir, meta, config.tensorboard), steps=args.steps,
            episodes=args.episodes, callbacks=plugin.callbacks(config, standard), stop=stop,
            seed=config.seed + agent.step_count, learn_reward=plugin.learn_reward,
            saved_game=checkpoint.read_episode(args.load, meta) if meta else None)
        if summary["checkpoint"] is None:  # the line above says why
            raise TrainingError(unsaved(run_dir, summary))
        print(f"checkpoint: {summary['checkpoint']} (step {summary['steps']:,}, "
              f"{summary['episodes']} episodes)", flush=True)
        if evaluation.final_test_due(config, agent, summary):
            summary["final_eval"] = evaluation.final_test(
                plugin, agent, config, run_dir, args.video, summary, stop)
            summary["interrupted"] = stop.requested
    finally:
        envs.close()
        if eval_env is not None:
            eval_env[0].close()  # writes the last recorded evaluation episode
    if args.video and not (summary["last_eval"] or summary.get("final_eval") or
                           config.video_every):
        print("--video: nothing recorded (no evaluation or final test was due in this run)",
              flush=True)
    if args.json:
        print(json.dumps(summary))
    return 0


def unsaved(run_dir, summary):
    """What is left when the run's last checkpoint could not be written."""
    newest = run_dir / "checkpoint.h5"
    left = (f"{newest} holds an earlier step" if newest.exists()
            else "no checkpoint of this run exists")
    return (f"the final checkpoint (step {summary['steps']:,}) was not written; {left}: free "
            f"some space, or choose another --run-dir")


def training_video(args, config, run_dir, meta):
    """VectorEnv's recording of lane 0's training games, or None (no --video, video_every=0)."""
    if not (args.video and config.video_every):
        return None
    # a single env counts the run's games, so the recorded ones are episodes 1, N+1, ...;
    # parallel envs count lane 0's games from this invocation's start
    start = int((meta or {}).get("episode", 0)) if config.num_envs == 1 else 0
    return {"folder": run_dir / "videos", "every": config.video_every, "start": start}


def run_callbacks(args, config, eval_env, plots, run_dir):
    found = callbacks.standard(config, eval_env, plots)
    if args.video and config.video_every:
        found.append(callbacks.TrainingVideo(run_dir / "videos"))
    return found


def show_command(args, plugins, default_preset):
    _, config, _ = resolve_config(args, plugins, default_preset)
    if args.seed is None and not args.load:
        config = config.replace(seed=None)  # not the seed a run would draw
    source = args.load or f"--config {args.config or default_preset}"
    print(show(config, f"{source} ({config.PLUGIN} report)"))
    return 0


def plot_command(argv, prog="main.py"):
    """`plot RUN` redraws a run's plots; `plot RUN RUN ... [--out F]` draws several runs (seeds
    of one preset) as their mean and spread."""
    out = None
    if "--out" in argv:
        at = argv.index("--out")
        if at + 1 >= len(argv):
            raise UserError("plot --out needs a file name, e.g. --out seeds.png")
        out, argv = argv[at + 1], argv[:at] + argv[at + 2:]
    if not argv:
        raise UserError(f"usage: {prog} plot RUN_DIR [RUN_DIR ...] [--out FILE]")
    for run_dir in argv:
        if not (Path(run_dir) / "log.csv").exists():
            raise UserError(f"{run_dir}: no log.csv there; give a run folder made by training")
    try:
        if len(argv) == 1 and out is None:
            for path in plotting.plot_run(Path(argv[0])):
                print(path)
        else:
            print(plotting.seeds_figure(argv, out or "seeds.png"))
    except OSError as error:  # a missing or read-only folder for the figure
        where = error.filename or out or argv[0]
        raise UserError(f"plot not written: {where}: {error.strerror}; choose a folder that "
                        f"exists and is writable") from None
    return 0


def guarded(command, interrupted="stopped during start-up ({}); nothing was written"):
    """Run `command()`: a user mistake is one line on stderr and exit 2, a TrainingError exit 1,
    an interrupt that reaches here (before the stop flag takes signals over, or its second
    one) a line saying which and exit 130 (143 for SIGTERM)."""
    before = stop_on_sigterm()
    try:
        return command()
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except SecondInterrupt:
        print("stopped at once (second interrupt): no new checkpoint", file=sys.stderr)
        return 130
    except Terminated:
        print(interrupted.format("SIGTERM"), file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print(interrupted.format("interrupted"), file=sys.stderr)
        return 130
    except TrainingError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    finally:  # an in-process caller (a notebook, the tests) gets its own handler back
        if before is not None:
            signal.signal(signal.SIGTERM, before)


def main(argv=None, plugins=None, prog="main.py", epilog=None, default_preset="thesis"):
    argv = sys.argv[1:] if argv is None else argv
    plugins = plugins or {}
    if argv and argv[0] == "plot":
        return guarded(lambda: plot_command(argv[1:], prog), "plot stopped ({})")
    return guarded(lambda: run(parse_args(argv, prog, epilog, plugins, default_preset), plugins,
                               default_preset))
