"""Episodes as mp4 files (`--video`), through imageio-ffmpeg (the `video` extra).

`EpisodeVideo` records every episode of the env it wraps: the reset frame and one frame per
step, streamed to the encoder as they come (memory stays flat however long the game), and
renamed to FOLDER/PREFIX-episode-K.mp4 when the episode ends, so a file never waits for a
later reset or a close and holds exactly steps + 1 frames. K goes on from the files already
in the folder: a resumed run or a second test never overwrites a recording. An episode cut
short (a stop, a close) leaves no file.

Training games (`video_every=N`) are recorded by the same wrapper on the first env, every Nth
game it starts; a finished one waits as FOLDER/.PREFIX-held.mp4 until the training loop,
which knows the run's episode numbers (a worker process does not), names it
PREFIX-episode-K.mp4 by `name_held`, K being the episode's number in log.csv.
"""
import os
import re
from pathlib import Path

import gymnasium as gym
import numpy as np

from keras_dqn.errors import UserError


def check_available():
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise UserError("--video needs imageio-ffmpeg: pip install imageio-ffmpeg (in a checkout: "
                        "pip install -e \".[video]\")") from None


def next_number(folder, prefix):
    """One more than the highest K of the folder's PREFIX-episode-K.mp4 files (0 if none)."""
    pattern = re.compile(rf"{re.escape(prefix)}-episode-(\d+)\.mp4$")
    numbers = [int(m.group(1)) for p in Path(folder).glob("*.mp4") if (m := pattern.match(p.name))]
    return max(numbers, default=-1) + 1


def held_path(folder, prefix):
    return Path(folder) / f".{prefix}-held.mp4"


def name_held(folder, prefix, number):
    """The held recording, if one waits, named PREFIX-episode-NUMBER.mp4: that episode's log
    row (a resumed run that replays an episode number replaces its video with the new game's)."""
    held = held_path(folder, prefix)
    if held.exists():
        os.replace(held, Path(folder) / f"{prefix}-episode-{number}.mp4")


class EpisodeVideo(gym.Wrapper):
    """Records the games it plays. `every`: one game of every N started, counting from
    `start` games already played (game `start` + 1 is recorded); `hold`: a finished game
    waits for `name_held` instead of taking the next free number."""

    resume_transparent = True  # a checkpoint's env snapshot looks through it

    def __init__(self, env, folder, prefix, every=1, start=0, hold=False):
        super().__init__(env)
        self.folder, self.prefix = Path(folder), prefix
        self.every, self.started, self.hold = every, start, hold
        self.fps = env.metadata.get("render_fps", 30)
        self.writer = self.tmp = None
        self.folder.mkdir(parents=True, exist_ok=True)
        self.episode = next_number(self.folder, prefix)

    def reset(self, **kwargs):
        result = self.env.reset(**kwargs)
        self._discard()
        due = self.started % self.every == 0
        self.started += 1
        if due:
            self._start(self.env.render())
        return result

    def step(self, action):
        result = self.env.step(action)
        if self.writer is not None:
            self._send(self.env.render())
            if result[2] or result[3]:
                self._finish()
        return result

    def drop_recording(self):
        """The game being recorded is not the one that goes on (a resumed game replaced it)."""
        self._discard()

    def close(self):
        self._discard()
        super().close()

    def _start(self, frame):
        import imageio_ffmpeg
        self.tmp = self.folder / f".{self.prefix}-{os.getpid()}-{id(self)}.partial.mp4"
        height, width = frame.shape[:2]
        self.writer = imageio_ffmpeg.write_frames(
            str(self.tmp), (width, height), fps=self.fps, macro_block_size=1,
            output_params=["-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2"])  # yuv420p needs even sides
        self.writer.send(None)  # starts the encoder
        self._send(frame)

    def _send(self, frame):
        self.writer.send(np.ascontiguousarray(frame[..., :3], dtype=np.uint8))

    def _finish(self):
        """Link the whole file under the first free number (a link never replaces a file, so
        two runs recording into one folder cannot overwrite each other), then drop the tmp."""
        self.writer.close()
        if self.hold:
            os.replace(self.tmp, held_path(self.folder, self.prefix))
            self.writer = self.tmp = None
            return
        self.episode = max(self.episode, next_number(self.folder, self.prefix))
        while True:
            path = self.folder / f"{self.prefix}-episode-{self.episode}.mp4"
            try:
                os.link(self.tmp, path)
                break
            except FileExistsError:
                self.episode += 1
            except OSError:  # a file system without hard links: rename, checked just before
                if path.exists():
                    self.episode += 1
                    continue
                os.replace(self.tmp, path)
                break
        self.tmp.unlink(missing_ok=True)
        self.writer = self.tmp = None
        self.episode += 1

    def _discard(self):
        """An episode that did not end (a stop, a close, a reset mid-game) is not written."""
        if self.writer is not None:
            self.writer.close()
            self.tmp.unlink(missing_ok=True)
            self.writer = self.tmp = None
