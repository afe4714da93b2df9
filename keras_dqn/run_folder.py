"""`Run`: a run folder and the counters that belong to the run rather than to the agent.

The folder holds `log.csv` (a row per episode), `checkpoint.h5` (+ replay), the best files,
the plots, `preprocessed.png` and TensorBoard scalars.
"""
import contextlib
import csv
import math
import os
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
        by an atomic rewrite, so a kill at any moment leaves the old log or the new one."""
        path = self.dir / "log.csv"
        rows = plotting.read_log(path) if path.exists() else []
        torn = path.exists() and _torn_tail(path)
        whole = rows[:-1] if torn else rows  # a row cut off mid-write is not kept
        kept = [r for r in whole if None not in r.values() and all(r.get(k) for k in LOG_FIELDS)
                and int(r["steps"]) <= step_count]
        self.scores = [float(r["score"]) for r in kept]
        if not path.exists() or torn or len(kept) < len(rows):
            tmp = path.with_name("log.csv.partial")
            try:
                with open(tmp, "w", newline="") as handle:
                    writer = csv.DictWriter(handle, LOG_FIELDS)
                    writer.writeheader()
                    writer.writerows({k: r[k] for k in LOG_FIELDS} for r in kept)
                checkpoint.fsync_rename(tmp, path)
            finally:
                tmp.unlink(missing_ok=True)
        self.log_file = open(path, "a", newline="")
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
    the holder, and changes nothing. The lock is an flock on the folder itself, which the OS
    drops when its holder dies, however it dies (kill -9 included); RUN/writer.pid names the
    holder while it runs. A folder this process made is removed if it is still empty at the
    end (a refused or interrupted start). Where the file system has no flock (Windows, NFS
    between machines) one writer a folder is left to the user, and a line says so."""
    run_dir = Path(run_dir)
    try:
        made = _make(run_dir)
    except OSError as error:
        raise UserError(f"run folder {run_dir} is not writable ({error.strerror}); choose "
                        f"another with --run-dir") from None
    handle, wrote = _lock(run_dir), False  # a refusal here leaves the holder's folder alone
    try:
        try:
            wrote = True  # a write the disk cut short leaves the file: it goes too
            (run_dir / WRITER).write_text(f"{os.getpid()}\n")
        except OSError as error:  # read-only, or a full disk
            raise UserError(f"run folder {run_dir} is not writable ({error.strerror}); choose "
                            f"another with --run-dir") from None
        yield run_dir
    finally:  # while the lock is still held: no other process is inside the folder
        if wrote:
            with contextlib.suppress(OSError):
                (run_dir / WRITER).unlink()
        if made:
            with contextlib.suppress(OSError):  # only an empty folder goes
                run_dir.rmdir()
        if handle is not None:
            os.close(handle)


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


def _lock(run_dir):
    """A descriptor of `run_dir` holding its exclusive flock, or None where flock is missing;
    UserError when another process holds it."""
    try:
        import fcntl
    except ImportError:
        print(f"note: {run_dir} cannot be locked on this OS: keep to one process a run folder",
              flush=True)
        return None
    handle = os.open(run_dir, os.O_RDONLY)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(handle)
        try:
            holder = f"pid {int((run_dir / WRITER).read_text())}"
        except (OSError, ValueError):
            holder = "pid not known yet"
        raise UserError(f"{run_dir} is being written by another process ({holder}); wait for "
                        f"it to end, or choose another --run-dir") from None
    except OSError as error:  # a file system without flock: go on unlocked, and say so
        os.close(handle)
        print(f"note: {run_dir} cannot be locked ({error.strerror}): keep to one process a "
              f"run folder", flush=True)
        return None
    return handle


def _torn_tail(path):
    """The file's last line has no newline: a write was cut off there."""
    with open(path, "rb") as handle:
        handle.seek(0, os.SEEK_END)
        if handle.tell() == 0:
            return True
        handle.seek(-1, os.SEEK_END)
        return handle.read(1) != b"\n"
