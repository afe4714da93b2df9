"""`Run`: a run folder and the counters that belong to the run rather than to the agent.

The folder holds `log.csv` (a row per episode), `checkpoint.h5` (+ replay), the best files,
the plots, `preprocessed.png` and TensorBoard scalars.
"""
import csv
import math
import os
import time
from pathlib import Path

import numpy as np

from keras_dqn import checkpoint
from keras_dqn import plotting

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


def _torn_tail(path):
    """The file's last line has no newline: a write was cut off there."""
    with open(path, "rb") as handle:
        handle.seek(0, os.SEEK_END)
        if handle.tell() == 0:
            return True
        handle.seek(-1, os.SEEK_END)
        return handle.read(1) != b"\n"
