"""The command line: train, resume, evaluate and plot, for the core and any report handed in.

`main(argv, reports)` is what `python main.py` and `python -m car_racing` run; `reports` maps a
report's name to its `Report` (or to a function giving one, so a package is imported only when
named). Every user mistake is one line on stderr and exit code 2; it is detected before
TensorFlow is imported wherever possible.
"""
import argparse
import contextlib
import json
import logging
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import gymnasium
import numpy as np

from keras_dqn import callbacks
from keras_dqn import checkpoint
from keras_dqn import environment
from keras_dqn import evaluation
from keras_dqn import plotting
from keras_dqn import report as reports_module
from keras_dqn import training
from keras_dqn import video
from keras_dqn.config import VERSION
from keras_dqn.overrides import apply_overrides, show
from keras_dqn.errors import SecondInterrupt, Terminated, TrainingError, UserError, stop_on_sigterm
from keras_dqn.lanes import Lanes
from keras_dqn.run_folder import Run, sole_writer

STOPPED = 130  # exit code of a test that a signal cut short: its figures are not a result


def parse_args(argv, prog="main.py", epilog=None, reports=None, default_preset="thesis"):
    subcommands = (f"Subcommands: `{prog} plot RUN_DIR` redraws a run's plots; `{prog} sweep "
                   f"--help`: many configurations and seeds on Ray Tune.")
    presets = reports_module.presets_help(reports or {}) if {"-h", "--help"} & set(argv) else ""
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


def resolve_config(args, reports, default_preset="thesis"):
    """(report, config, checkpoint metadata or None) from the preset or the checkpoint, then
    --env, --seed and --set; a seed left unset is drawn here and recorded."""
    meta = None
    if args.load:
        if args.config:
            raise UserError("--config cannot be combined with --load: the checkpoint's settings "
                            "are used (change them with --set)")
        meta, saved = checkpoint.inspect(args.load, reports)
        report, config = reports_module.find(saved.REPORT, reports), saved
    else:
        report, config = reports_module.find_preset(args.config or default_preset, reports)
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
    return report, config.validate(), meta


def check_run_dir(args, run_dir):
    """Training writes RUN/checkpoint.h5 and RUN/log.csv: refuse where that would overwrite a
    run other than the one being resumed (a best file's folder, a fresh start in a used one)."""
    held = [name for name in ("checkpoint.h5", "log.csv") if (run_dir / name).exists()]
    held += sorted(path.name for path in run_dir.glob("*best.h5"))
    newest = run_dir / "checkpoint.h5"
    resuming = args.load and newest.exists() and newest.samefile(args.load)
    if not held or resuming:
        return
    resume = f"resume with --load {newest}, or " if newest.exists() else ""
    if args.load:
        raise UserError(f"{args.load} is not {run_dir}'s newest state: training from it there "
                        f"would overwrite its {' and '.join(held)}; {resume}go on from "
                        f"{Path(args.load).name} in a new folder with --run-dir NEW")
    raise UserError(f"{run_dir} already holds a run ({', '.join(held)}); {resume}choose a new "
                    f"--run-dir")


def run_dir_of(args, config):
    """--run-dir, or --load's folder, or a new checkpoints/<env>-<time>."""
    if args.run_dir:
        return Path(args.run_dir)
    if args.load:
        return Path(args.load).parent
    slug = config.env_id.replace("/", "_")
    return Path("checkpoints") / f"{slug}-{time.strftime('%Y%m%d-%H%M%S')}"


def writable_run_dir(args, config):
    """The folder a test's videos go to (training holds its folder with `sole_writer`)."""
    run_dir = run_dir_of(args, config)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=run_dir):
            pass
    except OSError as error:
        raise UserError(f"run folder {run_dir} is not writable ({error.strerror}); "
                        f"choose another with --run-dir") from None
    return run_dir


def available_memory():
    """Bytes of memory free now, or None where the OS does not say (macOS has no
    SC_AVPHYS_PAGES, Windows no sysconf): the memory check is then skipped, not failed."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def replay_bytes(config, pipeline):
    frame = pipeline.frame_dtype.itemsize
    for size in pipeline.frame_shape:
        frame *= size
    slots = config.memory_size * (frame + 4 + 4 + 3)  # frame, action, reward, 3 flags
    if config.replay == "prioritized":  # the sum tree: 2 float64 nodes a leaf, 2^k leaves
        slots += 16 << max(0, (config.memory_size - 1).bit_length())
    return slots


def check_memory(config, pipeline):
    needed, free = replay_bytes(config, pipeline), available_memory()
    per = needed / config.memory_size
    print(f"replay memory: {config.memory_size:,} transitions, {needed / 1e9:.3g} GB "
          f"({per:,.0f} bytes each)", flush=True)
    if free is not None and needed > free:
        raise UserError(f"replay memory needs {needed / 1e9:.2f} GB but only {free / 1e9:.2f} GB "
                        f"is free; lower memory_size (--set memory_size=...)")


def quiet_tensorflow():
    """Import TensorFlow without its start-up banner: TF_CPP_MIN_LOG_LEVEL set from inside the
    process does not silence it, so stderr is closed for the import alone."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    logging.getLogger("absl").setLevel(logging.ERROR)
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:  # stderr comes back whatever happens, a Ctrl-C right after it was closed included
        os.dup2(null, 2)
        import tensorflow as tf
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)
    tf.get_logger().setLevel("ERROR")
    return tf


def observation_bounds(config, observation_space):
    """The env's observation box for normalize_inputs (None when the setting is off)."""
    if not config.normalize_inputs:
        return None
    low, high = (np.asarray(getattr(observation_space, name, np.inf), dtype=np.float64)
                 for name in ("low", "high"))
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise UserError(f"normalize_inputs: {config.env_id}'s observations have no finite "
                        f"bounds to scale by; set normalize_inputs=0")
    return low, high


def build_agent(report, config, pipeline, total_action, observation_space=None):
    """The agent for these settings, with the report's network builders and exploration rule;
    TensorFlow is imported here, quietly, and seeded."""
    tf = quiet_tensorflow()
    import keras
    from keras_dqn.agent import Agent  # imports TensorFlow: only once the settings are known good
    keras.utils.set_random_seed(config.seed)
    if config.deterministic:
        tf.config.experimental.enable_op_determinism()
    bounds = observation_bounds(config, observation_space)
    try:
        return Agent(total_action, input_dimension=pipeline.state_shape, config=config,
                     frame_dtype=pipeline.frame_dtype, observation_bounds=bounds,
                     exploration=report.exploration, builders=report.networks)
    except UserError:  # the network's own refusal already says what to change
        raise
    except Exception as error:  # Keras refusing the layers these settings make, or memory
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise UserError(f"network={config.network} cannot be built for states "
                        f"{pipeline.state_shape} with these settings ({type(error).__name__}: "
                        f"{reason}); check network, hidden_units, frame_size, frame_stack and memory_size"
                        ) from None


def prepared_agent(args, report, config, meta, env, pipeline, training=True):
    """The agent for `env`, with --load's checkpoint restored into it when one is given
    (for training: with its replay memory, and its training step traced up front)."""
    total_action = int(env.action_space.n)
    if meta is not None:
        checkpoint.check_fits(args.load, meta, pipeline.state_shape, total_action, config.env_id)
    if training:
        check_memory(config, pipeline)
    agent = build_agent(report, config, pipeline, total_action, env.observation_space)
    if training:
        agent.networks.trace()
    if meta is not None:
        replay_note = checkpoint.restore(args.load, agent, meta, with_replay=training)
        print(f"resumed {args.load}: step {agent.step_count:,}, training # "
              f"{agent.training_count:,}, epsilon {agent.epsilon:.4f}"
              + (f"; {replay_note}" if replay_note else ""), flush=True)
    return agent


def evaluation_env(report, config, run_dir, record, prefix="eval"):
    """The env tests and evaluations play, with every episode recorded to
    run_dir/videos/PREFIX-episode-K.mp4 when `record`."""
    env, pipeline = report.make_env(config, render_mode="rgb_array" if record else None,
                                    for_eval=True)
    if record:
        env = video.EpisodeVideo(env, run_dir / "videos", prefix)
    return env, pipeline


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


def evaluate_checkpoint(args, episodes, reports, default_preset="thesis"):
    """--load's checkpoint played for `episodes` test episodes: (result dict, config)."""
    report, config, meta = resolve_config(args, reports, default_preset)
    check_video(args)
    run_dir = writable_run_dir(args, config) if args.video else None
    print_note(config)
    env, pipeline = evaluation_env(report, config, run_dir, args.video, prefix="test")
    try:
        agent = prepared_agent(args, report, config, meta, env, pipeline, training=False)
        stop = training.StopFlag("stopping the test (nothing to save)").install()
        protocol = evaluation.protocol(config, env, episodes)
        print(f"protocol: {protocol}", flush=True)
        result = evaluation.evaluate(agent, env, pipeline, episodes, stop=stop,
                                     seed=config.seed + 1)
        result["protocol"] = protocol
    finally:
        env.close()  # writes the last recorded episode
    return result, config


def evaluate_command(args, reports, default_preset):
    result, _ = evaluate_checkpoint(args, args.evaluate, reports, default_preset)
    print(evaluation.describe(result))
    if args.json:
        print(json.dumps(result))
    return 0 if result["complete"] else STOPPED


def run(args, reports, default_preset="thesis"):
    """Train (fresh or resumed) as the arguments say, then the final test when it is due."""
    if args.evaluate is not None:
        return evaluate_command(args, reports, default_preset)
    if args.show:
        return show_command(args, reports, default_preset)
    named = args.run_dir or (args.load and Path(args.load).parent)
    if named and not args.run_dir and not Path(named).is_dir():
        named = None  # no such checkpoint: resolve_config says so, and no folder is made
    with contextlib.ExitStack() as held:
        if named:  # held before the checkpoint is read or the folder checked: no other writer
            held.enter_context(sole_writer(named))
        report, config, meta = resolve_config(args, reports, default_preset)
        check_video(args, config)
        print_note(config)
        run_dir = run_dir_of(args, config)
        if not named:
            held.enter_context(sole_writer(run_dir))
        check_run_dir(args, run_dir)
        return train_in(run_dir, args, report, config, meta)


def train_in(run_dir, args, report, config, meta):
    """The training run in `run_dir` (this process its one writer), then its final test."""
    lanes = Lanes(config, report.make_env, training_video(args, config, run_dir, meta))
    try:
        agent = prepared_agent(args, report, config, meta, lanes, lanes.pipeline)
    except BaseException:  # a refusal (or Ctrl-C) before training: the env workers end too
        lanes.close()
        raise
    stop = training.StopFlag().install()
    print(f"run folder: {run_dir}  (env {config.env_id}, seed {config.seed}, "
          f"{config.num_envs} env{'s' if config.num_envs > 1 else ''}, "
          f"{agent.networks.precision})", flush=True)
    eval_env = evaluation_env(report, config, run_dir, args.video) if config.eval_every else None
    try:
        summary = training.train(
            agent, lanes, config, Run(run_dir, meta, config.tensorboard), args.steps,
            args.episodes, report.callbacks(config, run_callbacks(args, config, eval_env,
                                                                  report.plots, run_dir)),
            stop, config.seed + agent.step_count,
            checkpoint.read_episode(args.load, meta) if meta else None, report.learn_reward)
        if summary["checkpoint"] is None:  # the line above says why
            raise TrainingError(unsaved(run_dir, summary))
        print(f"checkpoint: {summary['checkpoint']} (step {summary['steps']:,}, "
              f"{summary['episodes']} episodes)", flush=True)
        if final_test_due(config, agent, summary):
            summary["final_eval"] = final_test(report, agent, config, run_dir, args.video,
                                               summary, stop)
            summary["interrupted"] = stop.requested
    finally:
        lanes.close()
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
    """Lanes' recording of lane 0's training games, or None (no --video, video_every=0)."""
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


def show_command(args, reports, default_preset):
    _, config, _ = resolve_config(args, reports, default_preset)
    if args.seed is None and not args.load:
        config = config.replace(seed=None)  # not the seed a run would draw
    source = args.load or f"--config {args.config or default_preset}"
    print(show(config, f"{source} ({config.REPORT} report)"))
    return 0


def final_test_due(config, agent, summary):
    """The run's budget is spent (max_steps, or none set) and nothing stopped it."""
    return bool(config.final_eval_episodes and not summary["interrupted"]
                and (config.max_steps is None or agent.step_count >= config.max_steps))


def final_test(report, agent, config, run_dir, record, summary, stop):
    """Test for final_eval_episodes (with the best evaluation's weights when final_eval_best,
    the assignment's best_weights) and say whether the env is solved."""
    source, best = "the final weights", summary.get("best_path")
    if config.final_eval_best and best and Path(best).exists():
        checkpoint.inspect(best, {report.name: report})  # complete and undamaged, or one line
        agent.networks.set_weights(checkpoint.load_network(best).get_weights())
        source = f"the best weights ({Path(best).name})"
    env, pipeline = evaluation_env(report, config, run_dir, record, prefix="final-test")
    try:
        protocol = evaluation.protocol(config, env, config.final_eval_episodes)
        print(f"final test protocol: {protocol}", flush=True)
        result = evaluation.evaluate(agent, env, pipeline, config.final_eval_episodes,
                                     stop=stop, seed=config.seed + 10_000)
        result["protocol"] = protocol
    finally:
        env.close()
    threshold = gymnasium.spec(environment.resolve_env_id(config.env_id)[0]).reward_threshold
    verdict = ""
    if threshold is not None:  # only a whole test is judged
        result["solved"] = result["complete"] and result["mean"] >= threshold
        verdict = ("" if not result["complete"] else
                   f": solved (threshold {threshold:g})" if result["solved"]
                   else f": not solved (threshold {threshold:g})")
    print(evaluation.describe(result, f"Final evaluation with {source}") + verdict, flush=True)
    return result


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


def main(argv=None, reports=None, prog="main.py", epilog=None, default_preset="thesis"):
    argv = sys.argv[1:] if argv is None else argv
    reports = reports or {}
    if argv and argv[0] == "plot":
        return guarded(lambda: plot_command(argv[1:], prog), "plot stopped ({})")
    return guarded(lambda: run(parse_args(argv, prog, epilog, reports, default_preset), reports,
                               default_preset))
