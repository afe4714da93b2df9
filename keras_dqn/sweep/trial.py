"""One trial of a sweep, played in a Ray worker: the ordinary run `python -m MODULE ...` in a
process of its own, started afresh or gone on with from its checkpoint, its output in
TRIAL/output.log, its attempts in TRIAL/attempts.json, TRIAL/result.json once it finished."""
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from keras_dqn.sweep.plan import read_state, write_json

RESULT, OUTPUT, LOCK, ATTEMPTS = "result.json", "output.log", "trial.lock", "attempts.json"
WRITER = "writer.pid"  # run_folder.WRITER (not imported: a Ray worker needs no matplotlib)
PROJECT = Path(__file__).resolve().parents[2]  # the folder holding keras_dqn/


class TrialFailed(Exception):
    """The trial's run exited with an error, or a signal stopped it before its end."""


def death_signal():
    """A preexec_fn: the trial's process gets SIGTERM (it checkpoints and exits) when the
    Ray worker that started it dies, however it dies. PR_SET_PDEATHSIG fires when the forking
    *thread* ends, so Popen stays on the thread that waits for the child. prctl is looked up
    here, in the parent: a child forked from a threaded process only calls it. Linux only."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes
    prctl, parent = ctypes.CDLL(None, use_errno=True).prctl, os.getpid()

    def arm():
        prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the worker died before the signal was armed
            os._exit(1)
    return arm


@contextlib.contextmanager
def trial_lock(folder):
    """Held while a process plays the trial (its process inherits it), so a resumed sweep
    waits for a stopped one's trial to finish saving before it goes on with it."""
    import fcntl  # POSIX only, as sweeps are
    handle = open(folder / LOCK, "a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield handle
    finally:
        handle.close()


def holder(folder):
    """The pid written in TRIAL/trial.lock when another process holds it now, else None."""
    import fcntl
    path = folder / LOCK
    if not path.exists():
        return None
    with open(path) as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return handle.read().strip() or "?"
    return None


def attempt_argv(folder, trial):
    """Go on from the trial's checkpoint, or start it (what a run stopped before its first
    checkpoint left is moved to TRIAL/unfinished-K/: nothing is deleted)."""
    newest = folder / "checkpoint.h5"
    if newest.exists():
        return ["--load", str(newest)]
    left = [p for p in folder.iterdir()
            if p.name not in (OUTPUT, LOCK, ATTEMPTS, WRITER) and not p.name.startswith("unfinished-")]
    if left:
        aside = folder / f"unfinished-{len(list(folder.glob('unfinished-*'))) + 1}"
        aside.mkdir()
        for path in left:
            path.rename(aside / path.name)
    return [*trial["argv"], "--run-dir", str(folder)]


def begin_attempt(folder):
    """The trial's attempts with a new one begun: each its start, exit code and seconds. One
    whose process died with its sweep never wrote its end: it lasted until its last output
    (its checkpoint's line)."""
    path = folder / ATTEMPTS
    attempts = json.loads(path.read_text()) if path.exists() else []
    if attempts and "seconds" not in attempts[-1]:
        log = folder / OUTPUT
        ended = log.stat().st_mtime if log.exists() else attempts[-1]["start"]
        attempts[-1].update(exit=None, seconds=round(ended - attempts[-1]["start"], 1))
    attempts.append({"start": time.time()})
    write_json(path, attempts)
    return attempts


def last_json(text):
    for line in reversed(text.splitlines()):
        if line.startswith("{"):
            with contextlib.suppress(ValueError):
                return json.loads(line)
    return None


def run_process(folder, argv, lock, cpus):
    """`argv` as the trial's process, its output appended to TRIAL/output.log; returns (exit
    code, its --json summary or None)."""
    threads = str(cpus)
    env = {**os.environ, "OMP_NUM_THREADS": threads, "TF_NUM_INTRAOP_THREADS": threads,
           "TF_NUM_INTEROP_THREADS": threads}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PROJECT), env.get("PYTHONPATH")]))
    with open(folder / OUTPUT, "a") as log:
        log.write(f"$ {' '.join(argv[1:])}\n")
        log.flush()
        at = log.tell()
        process = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL, env=env, cwd=folder,
                                   start_new_session=True, pass_fds=[lock.fileno()],
                                   preexec_fn=death_signal())
        lock.truncate(0)
        lock.write(str(process.pid))
        lock.flush()
        try:
            code = process.wait()
        except BaseException:
            if sys.platform.startswith("linux"):
                raise  # death_signal tells it, once, as this thread ends (a second would stop it at once)
            process.terminate()
            process.wait()
            raise
    with open(folder / OUTPUT) as log:
        log.seek(at)
        return code, last_json(log.read())


def play_trial(sweep_dir, trial, module, cpus):
    """Play the trial to its end (or go on with it); returns its result (also
    TRIAL/result.json). TrialFailed when its run fails or a signal stops it first."""
    folder = Path(sweep_dir) / trial["name"]
    folder.mkdir(parents=True, exist_ok=True)
    with trial_lock(folder) as lock:
        if (folder / RESULT).exists():
            return json.loads((folder / RESULT).read_text())
        argv = [sys.executable, "-m", module, *attempt_argv(folder, trial), "--json"]
        attempts = begin_attempt(folder)
        code, summary = run_process(folder, argv, lock, cpus)
        attempts[-1].update(exit=code, seconds=round(time.time() - attempts[-1]["start"], 1))
        write_json(folder / ATTEMPTS, attempts)
        if code != 0 or summary is None or summary.get("interrupted"):
            raise TrialFailed(failure(folder, code))
        result = {"trial": trial["name"], "configuration": trial["configuration"],
                  "seed": trial["seed"], "summary": summary,
                  "wall_seconds": round(sum(a["seconds"] for a in attempts), 1)}
        write_json(folder / RESULT, result)
        return result


def failure(folder, code):
    """Why the trial's last attempt did not finish, in a few words: its exit and last error."""
    lines = (folder / OUTPUT).read_text().splitlines()
    errors = [line for line in lines if line.startswith("error: ")]
    why = f"exit {code}" if code else "stopped before its end"
    return f"{why}{': ' + errors[-1] if errors and code else ''}"


def tune_trial(params):
    """The Ray Tune trainable: one trial of the sweep named in `params`. A trial that fails is
    reported, not raised (its reason is in TRIAL/output.log), so Ray prints no traceback."""
    from ray import tune
    state = read_state(params["sweep_dir"])
    trial = next(t for t in state["trials"] if t["name"] == params["trial"])
    try:
        result = play_trial(params["sweep_dir"], trial, state["module"], params["cpus"])
    except TrialFailed as error:
        tune.report({"finished": 0, "why": str(error)})
        return
    final = result["summary"].get("final_eval") or {}
    tune.report({"finished": 1, "final_mean": final.get("mean", float("nan")),
                 "steps": result["summary"]["steps"], "wall_seconds": result["wall_seconds"]})
