"""`Run`: a run folder and the counters that belong to the run rather than to the agent.

The folder holds `log.csv` (a row per episode), `checkpoint.h5` (+ replay), the best files,
the plots, `preprocessed.png` and TensorBoard scalars. `sole_writer` holds it for one process;
`check_run_dir` refuses a start that would overwrite another run in it.
"""
import contextlib
import csv
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from keras_dqn import checkpoint
from keras_dqn import plotting
from keras_dqn.errors import UserError

WRITER = "writer.pid"  # names the process that holds the folder, while it holds it

LOG_FIELDS = ["episode", "steps", "episode_steps", "score", "epsilon", "loss", "training_count",
              "avg100", "wall_time"]


class Run:
    def __init__(self, run_dir, state=None, tensorboard=False):
        self.dir = Path(run_dir)
        state = state or {}
        self.episode = int(state.get("episode", 0))
        self.best_mean = float(state.get("best_mean", -math.inf))
        self.best_path = state.get("best_path")  # the best evaluation's checkpoint
        self.wall_offset = float(state.get("wall_time", 0.0))
        # an evaluation a stop cut short: the resumed run plays it first (resume.py)
        self.eval_pending = bool(state.get("eval_pending", False))
        self.started = time.time()
        self.scores = []
        self.tensorboard, self.writer, self.log_file = tensorboard, None, None

    @property
    def checkpoint_path(self):
        return self.dir / "checkpoint.h5"

    def wall_time(self):
        return self.wall_offset + time.time() - self.started

    def state(self):
        return {"episode": self.episode, "best_mean": self.best_mean,
                "best_path": self.best_path, "wall_time": self.wall_time(),
                "eval_pending": self.eval_pending}

    def open_log(self, step_count):
        """Continue log.csv: rows after the checkpoint's step (an interrupted tail) are dropped,
        by an atomic rewrite, so a kill at any moment leaves the old log or the new one; so are
        rows with a field short or over. A log with other columns, or text where a row's
        steps or score should be, is refused before anything changes; so is a disk that
        cannot take the rewrite."""
        path = self.dir / "log.csv"
        rows = plotting.log_rows(path, "mend it or move it away to resume") if path.exists() else []
        torn = path.exists() and _torn_tail(path)
        whole = rows[:-1] if torn else rows  # a row cut off mid-write is not kept
        _check_header(path, rows)
        complete = [r for r in whole if None not in r  # no extra fields, none missing
                    and all(r.get(k) not in (None, "") for k in LOG_FIELDS)]
        _check_numbers(path, complete)
        kept = [r for r in complete if int(r["steps"]) <= step_count]
        self.scores = [float(r["score"]) for r in kept]
        try:
            if not path.exists() or torn or len(kept) < len(rows):
                _rewrite_log(path, kept)
            self.log_file = open(path, "a", newline="")
        except OSError as error:
            raise UserError(f"{path} cannot be written ({error.strerror or error}); it is as "
                            f"it was: free some space, or resume into another --run-dir") from None
        self.log = csv.DictWriter(self.log_file, LOG_FIELDS)

    def log_episode(self, row):
        self.log.writerow(row)
        self.log_file.flush()

    def scalars(self, step, values):
        """TensorBoard scalars at `step` (finite ones; none when tensorboard is off)."""
        if not self.tensorboard:
            return
        import tensorflow as tf  # here, not at the top: the CLI imports TensorFlow quietly
        if self.writer is None:
            self.writer = tf.summary.create_file_writer(str(self.dir / "tensorboard"))
        with self.writer.as_default(step=step):
            for name, value in values.items():
                if value is not None and np.isfinite(value):
                    tf.summary.scalar(name, value)

    def close(self):
        if self.log_file:
            self.log_file.close()
        if self.writer is not None:
            self.writer.close()


@contextlib.contextmanager
def sole_writer(run_dir):
    """Held while this process writes `run_dir`, from before it reads or checks anything there
    until its last write: another process asking for the folder meanwhile gets one line naming
    the holder, and changes nothing. The lock is an flock on RUN/writer.pid, which names the
    holder; the OS drops it when its holder dies, however it dies (kill -9 included), and
    NFS clients hold it on the server (Linux sends an flock there as a whole-file lock). A
    folder this process made is removed if it is still empty at the end (a refused or
    interrupted start). Where there is no flock (Windows, or a file system without locks) one
    writer a folder is left to the user, and a line says so."""
    run_dir = Path(run_dir)
    made = _writable(_make, run_dir)
    try:
        handle = _writable(_lock, run_dir)  # a refusal here leaves the holder's folder alone
    except UserError:
        if made:  # no holder can be inside a folder this process made and could not lock
            with contextlib.suppress(OSError):
                run_dir.rmdir()
        raise
    try:
        _writable(_claim, run_dir, handle)
        yield run_dir
    finally:  # while the lock is still held: no other process is inside the folder
        with contextlib.suppress(OSError):  # a write the disk cut short goes too
            (run_dir / WRITER).unlink()
        if made:
            with contextlib.suppress(OSError):  # only an empty folder goes
                run_dir.rmdir()
        if handle is not None:
            os.close(handle)


def check_run_dir(run_dir, load=None):
    """Training writes RUN/checkpoint.h5 and RUN/log.csv: refuse where that would overwrite a
    run other than the one being resumed (a best file's folder, a fresh start in a used one)."""
    held = [name for name in ("checkpoint.h5", "log.csv") if (run_dir / name).exists()]
    held += sorted(path.name for path in run_dir.glob("*best.h5"))
    newest = run_dir / "checkpoint.h5"
    resuming = load and newest.exists() and newest.samefile(load)
    if not held or resuming:
        return
    resume = f"resume with --load {newest}, or " if newest.exists() else ""
    if load:
        raise UserError(f"{load} is not {run_dir}'s newest state: training from it there "
                        f"would overwrite its {' and '.join(held)}; {resume}go on from "
                        f"{Path(load).name} in a new folder with --run-dir NEW")
    raise UserError(f"{run_dir} already holds a run ({', '.join(held)}); {resume}choose a new "
                    f"--run-dir")


def run_dir_of(config, run_dir=None, load=None):
    """--run-dir, or --load's folder, or a new checkpoints/<env>-<time>."""
    if run_dir:
        return Path(run_dir)
    if load:
        return Path(load).parent
    slug = config.env_id.replace("/", "_")
    return Path("checkpoints") / f"{slug}-{time.strftime('%Y%m%d-%H%M%S')}"


def writable_run_dir(config, run_dir=None, load=None):
    """The folder a test's videos go to (training holds its folder with `sole_writer`)."""
    run_dir = run_dir_of(config, run_dir, load)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=run_dir):
            pass
    except OSError as error:
        raise UserError(f"run folder {run_dir} is not writable ({error.strerror}); "
                        f"choose another with --run-dir") from None
    return run_dir


def _writable(step, run_dir, *args):
    """`step(run_dir, ...)`, with an OSError (read-only, a full disk) as one line."""
    try:
        return step(run_dir, *args)
    except OSError as error:
        raise UserError(f"run folder {run_dir} is not writable ({error.strerror}); choose "
                        f"another with --run-dir") from None


def _make(run_dir):
    """Make `run_dir` (its parents too); True when this process made it."""
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    try:
        run_dir.mkdir()
    except FileExistsError:
        if not run_dir.is_dir():
            raise
        return False
    return True


def _claim(run_dir, handle):
    """Write this process's pid into RUN/writer.pid (through the locked descriptor)."""
    line = f"{os.getpid()}\n".encode()
    if handle is None:
        (run_dir / WRITER).write_bytes(line)
        return
    os.ftruncate(handle, 0)
    os.write(handle, line)


def _lock(run_dir):
    """A descriptor of RUN/writer.pid holding its exclusive flock, or None where there is no
    flock; UserError when another process holds it."""
    try:
        import fcntl
    except ImportError:
        print(f"note: {run_dir} cannot be locked on this OS: keep to one process a run folder",
              flush=True)
        return None
    path = run_dir / WRITER
    while True:
        handle = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(handle)
            raise UserError(f"{run_dir} is being written by another process ({_holder(path)}); "
                            f"wait for it to end, or choose another --run-dir") from None
        except OSError as error:  # a file system without locks: go on unlocked, and say so
            os.close(handle)
            print(f"note: {run_dir} cannot be locked ({error.strerror}): keep to one process "
                  f"a run folder", flush=True)
            return None
        if _still_there(handle, path):
            return handle
        os.close(handle)  # its holder removed it as it ended: lock the one there now


def _still_there(handle, path):
    try:
        return os.stat(path).st_ino == os.fstat(handle).st_ino
    except FileNotFoundError:
        return False


def _holder(path):
    try:
        return f"pid {int(path.read_text())}"
    except (OSError, ValueError):
        return "pid not known yet"


def _check_header(path, rows):
    """A UserError where log.csv's columns are not this tool's: its rows would all be lost."""
    missing = [name for name in LOG_FIELDS if rows and name not in rows[0]]
    if missing:
        raise UserError(f"{path}: no column {', '.join(missing)}; it is not this tool's log: "
                        f"move it away to resume") from None


def _check_numbers(path, rows):
    """A UserError naming the first row whose steps or score is not a number."""
    for row in rows:
        for name, kind in (("steps", int), ("score", float)):
            try:
                kind(row[name])
            except ValueError:
                raise UserError(f"{path}: episode {row['episode']} has {name}={row[name]!r}, "
                                f"not a number; mend or delete that row to resume") from None


def _rewrite_log(path, rows):
    tmp = path.with_name("log.csv.partial")
    try:
        with open(tmp, "w", newline="") as handle:
            writer = csv.DictWriter(handle, LOG_FIELDS)
            writer.writeheader()
            writer.writerows({k: r[k] for k in LOG_FIELDS} for r in rows)
        checkpoint.fsync_rename(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _torn_tail(path):
    """The file's last line has no newline: a write was cut off there."""
    with open(path, "rb") as handle:
        handle.seek(0, os.SEEK_END)
        if handle.tell() == 0:
            return True
        handle.seek(-1, os.SEEK_END)
        return handle.read(1) != b"\n"
