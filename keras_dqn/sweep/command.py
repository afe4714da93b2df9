"""`main.py sweep`: the command line, and the Ray driver that has Ray Tune play the trials."""
import argparse
import contextlib
import importlib
import os
import shutil
import signal
import sys
import time
from pathlib import Path

from keras_dqn.errors import UserError
from keras_dqn.sweep.plan import STATE, plan, read_state, write_json
from keras_dqn.sweep.summary import describe_trial, finished, write_summary
from keras_dqn.sweep.trial import PROJECT, holder, trial_lock, tune_trial

POSIX_LOCKS = sys.platform != "win32"  # the sweep's folder and trial locks are flocks
NO_RAY = ("sweeps run on Ray Tune, which is not installed here: pip install -e \".[sweep]\" "
          "(or pip install \"ray[tune]\")")


def parse_args(argv, default_preset, prog):
    parser = argparse.ArgumentParser(
        prog=prog, description="Many configurations and seeds as trials on Ray Tune.",
        epilog="A grid value list is KEY=V1,V2 (KEY=64,64/256,256 for a list setting such as "
               "hidden_units); with --samples N a range KEY=A..B, KEY=log:A..B or KEY=int:A..B is "
               "drawn for each of N configurations (crossed with the lists).")
    parser.add_argument("--config", help=f"preset (default {default_preset})")
    parser.add_argument("--env", help="Gymnasium id for every trial")
    parser.add_argument("--grid", nargs="+", action="extend", default=[], metavar="KEY=VALUES",
                        help="settings to vary: KEY=V1,V2 lists, or ranges with --samples")
    parser.add_argument("--samples", type=int, default=0, help="N random draws of the ranges")
    parser.add_argument("--seeds", type=int, default=1, help="seeds per configuration")
    parser.add_argument("--seed", type=int, default=0, help="the first seed (default 0); it "
                                                            "also seeds the draws")
    parser.add_argument("--steps", type=int, help="each trial's budget in env steps (max_steps)")
    parser.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                        help="settings for every trial, as a run's --set")
    parser.add_argument("--sweep-dir", help="sweep folder (default checkpoints/sweep-<preset>-<time>)")
    parser.add_argument("--resume", metavar="SWEEP_DIR", help="go on with a stopped sweep")
    parser.add_argument("--cpus-per-trial", type=int, help="CPUs Ray gives each trial (default 1)")
    parser.add_argument("--address", help="a running Ray cluster: auto, or ray://HOST:PORT")

    def error(message):
        raise UserError(f"{message} (see {prog} --help)")
    parser.error = error
    args = parser.parse_args(argv)
    check_args(args)
    return args


def check_args(args):
    for name in ("samples", "seeds", "steps", "cpus_per_trial"):
        value, least = getattr(args, name), 0 if name == "samples" else 1
        if value is not None and value < least:
            raise UserError(f"--{name.replace('_', '-')} {value}: must be at least {least}")
    if args.seed < 0:
        raise UserError(f"--seed {args.seed}: must not be negative")
    if args.cpus_per_trial and not args.address and args.cpus_per_trial > cores():
        raise UserError(f"--cpus-per-trial {args.cpus_per_trial}: this machine has {cores()} "
                        f"cores, so no trial would ever start")
    if args.resume:
        given = [flag for flag, value in (("--config", args.config), ("--env", args.env),
                                          ("--grid", args.grid), ("--samples", args.samples),
                                          ("--steps", args.steps), ("--set", args.set),
                                          ("--sweep-dir", args.sweep_dir),
                                          ("--seeds", args.seeds != 1), ("--seed", args.seed))
                 if value]
        if given:
            raise UserError(f"--resume goes on with the sweep's own settings ({STATE}); drop "
                            f"{', '.join(given)}")


def cores():
    """The cores this process may use (its affinity, as a container or taskset limits it)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def import_ray():
    try:
        importlib.import_module("ray.tune")
    except ImportError:
        raise UserError(NO_RAY) from None
    return importlib.import_module("ray")


def start_ray(ray, address, cpus):
    """Ray on this machine (address None), or connected to a running cluster."""
    os.environ["PYTHONPATH"] = os.pathsep.join(
        filter(None, [str(PROJECT), os.environ.get("PYTHONPATH")]))  # the workers import us
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"  # Ctrl-C reaches us: trials checkpoint
    # a dead worker's trial gets SIGTERM (and checkpoints) from trial.death_signal, not
    # SIGKILL; this reaches the Ray started here only (a cluster's nodes need it set there)
    os.environ["RAY_kill_child_processes_on_worker_exit"] = "0"
    quiet = dict(log_to_driver=False, logging_level="ERROR", configure_logging=True)
    if not address:
        ray.init(address="local", num_cpus=cores(), include_dashboard=False,
                 object_store_memory=100 * 2 ** 20, **quiet)
        return
    try:
        ray.init(address=address, **quiet)
    except (ConnectionError, RuntimeError, ValueError) as error:
        reason = str(error).strip().splitlines()[0] if str(error).strip() else ""
        raise UserError(f"--address {address}: no Ray cluster answered ({reason}); start one "
                        f"with `ray start --head`, or leave --address out") from None
    have = ray.cluster_resources().get("CPU", 0)
    if cpus > have:
        raise UserError(f"--cpus-per-trial {cpus}: the cluster has {have:g} CPUs, so no "
                        f"trial would ever start")


def progress_callback(sweep_dir):
    """A Ray Tune callback printing a line as each trial starts and ends."""
    from ray import tune

    class Progress(tune.Callback):
        def on_trial_start(self, iteration, trials, trial, **info):
            print(f"trial {trial.config['trial']}: started", flush=True)

        def on_trial_result(self, iteration, trials, trial, result, **info):
            print(f"trial {describe_trial(sweep_dir, trial.config['trial'], result.get('why'))}",
                  flush=True)

        def on_trial_error(self, iteration, trials, trial, **info):
            print(f"trial {describe_trial(sweep_dir, trial.config['trial'], 'an error')}",
                  flush=True)
    return Progress()


def wait_for_stopped(sweep_dir, pending):
    """A trial whose process from a stopped sweep is still saving is waited for, saying so."""
    for name in pending:
        pid = holder(Path(sweep_dir) / name)
        if pid:
            print(f"trial {name}: its process from before (pid {pid}) is still stopping; "
                  f"waiting for it", flush=True)
            with trial_lock(Path(sweep_dir) / name):
                pass


def run_trials(ray, sweep_dir, pending, cpus):
    """Ray Tune plays the pending trials, `cpus` each (Ray already started)."""
    from ray import tune
    tuner = tune.Tuner(
        tune.with_resources(tune_trial, {"cpu": cpus}),
        param_space={"sweep_dir": str(sweep_dir), "cpus": cpus,
                     "trial": tune.grid_search(pending)},
        tune_config=tune.TuneConfig(reuse_actors=False),
        run_config=tune.RunConfig(name="tune", storage_path=str(Path(sweep_dir) / "ray"),
                                  verbose=0, callbacks=[progress_callback(sweep_dir)],
                                  failure_config=tune.FailureConfig(max_failures=0)))
    tuner.fit()


def new_sweep_dir(args, preset_name):
    sweep_dir = Path(args.sweep_dir or Path("checkpoints") /
                     f"sweep-{preset_name}-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        if sweep_dir.exists() and not sweep_dir.is_dir():
            raise UserError(f"--sweep-dir {sweep_dir} is a file; choose a folder")
        if (sweep_dir / STATE).exists():
            raise UserError(f"{sweep_dir} already holds a sweep; go on with it with --resume "
                            f"{sweep_dir}, or choose a new --sweep-dir")
        if sweep_dir.exists() and any(sweep_dir.iterdir()):
            raise UserError(f"{sweep_dir} is not empty; choose a new --sweep-dir")
        sweep_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UserError(f"sweep folder {sweep_dir} cannot be made ({error.strerror}); choose "
                        f"another with --sweep-dir") from None
    return sweep_dir.resolve()


@contextlib.contextmanager
def sweep_lock(sweep_dir, fresh):
    """One sweep command a folder at a time; a fresh sweep that is refused or interrupted
    before its state is written leaves no folder behind."""
    import fcntl  # POSIX: `command` refuses a sweep on Windows first
    handle = open(Path(sweep_dir) / "sweep.lock", "a")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        raise UserError(f"{sweep_dir}: another sweep is playing it now") from None
    try:
        yield
    except BaseException:
        if fresh and not (Path(sweep_dir) / STATE).exists():
            shutil.rmtree(sweep_dir, ignore_errors=True)
        raise
    finally:
        handle.close()


def command(argv, plugins, default_preset="thesis", module="keras_dqn", prog="main.py sweep"):
    """`main.py sweep ...`: plan the trials (or read them back with --resume), play the
    unfinished ones on Ray Tune, then print and write the summary. Exit 0 when every trial
    finished, 1 when one did not, 130 when interrupted. Each trial is `python -m MODULE`;
    `prog` is the command the user typed, for the help and the line on how to go on."""
    if not POSIX_LOCKS:
        raise UserError("sweeps lock their folders and trials with POSIX file locks, which "
                        "Windows lacks: run them on Linux or macOS (or in WSL)")
    args = parse_args(argv, default_preset, prog)
    fresh = not args.resume
    if fresh:
        cpus = args.cpus_per_trial or 1
        state = plan(args, plugins, default_preset, module, max(1, cores() // cpus))
        import_ray()  # refused before the folder is made
        sweep_dir = new_sweep_dir(args, state["preset"])
    else:
        sweep_dir = Path(args.resume).resolve()
        state = read_state(sweep_dir)
        cpus = args.cpus_per_trial or state["cpus_per_trial"]
    pending = [t["name"] for t in state["trials"] if not finished(sweep_dir, t)]
    ray = import_ray() if pending else None
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even where started ignoring it
    interrupted = False
    with sweep_lock(sweep_dir, fresh):
        try:
            if pending:
                start_ray(ray, args.address, cpus)
            if fresh:
                write_json(sweep_dir / STATE, state)
            say_start(sweep_dir, state, pending, cpus)
            if pending:
                wait_for_stopped(sweep_dir, pending)
                run_trials(ray, sweep_dir, pending, cpus)
        except (KeyboardInterrupt, SystemExit):  # Ctrl-C, or SIGTERM through Ray's handler
            if not (sweep_dir / STATE).exists():
                raise KeyboardInterrupt from None
            interrupted = True
        finally:
            if ray is not None and ray.is_initialized():
                ray.shutdown()
        return finish(sweep_dir, state, prog, interrupted)


def say_start(sweep_dir, state, pending, cpus):
    configurations, seeds = len(state["configurations"]), len(state["seeds"])
    print(f"sweep {sweep_dir}: {len(state['trials'])} trials ({configurations} configuration"
          f"{'s' if configurations > 1 else ''} × {seeds} seed{'s' if seeds > 1 else ''}), "
          f"{len(pending)} to play, {cpus} CPU{'s' if cpus > 1 else ''} each", flush=True)


def finish(sweep_dir, state, prog, interrupted):
    """The summary, and the exit code with a line on how to go on when a trial is left."""
    write_summary(sweep_dir, state)
    left = [t["name"] for t in state["trials"] if not finished(sweep_dir, t)]
    if not left:
        return 0
    why = "stopped (interrupted)" if interrupted else "did not finish every trial"
    print(f"sweep {why}: {len(left)} of {len(state['trials'])} trials unfinished; go on with: "
          f"{'python ' + prog if prog.startswith('main.py') else prog} --resume {sweep_dir}",
          file=sys.stderr)
    return 130 if interrupted else 1


def main(argv, plugins, default_preset, module, prog):
    """`PROG ARGV` as `main.py sweep` and `python -m car_racing sweep` dispatch it: a user
    mistake one line and exit 2, as every command here."""
    from keras_dqn import cli
    return cli.guarded(lambda: command(argv, plugins, default_preset, module, prog),
                       "sweep stopped during start-up ({})")
