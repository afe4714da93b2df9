"""Episodes as mp4 files (`--video`), through imageio-ffmpeg (the `video` extra).

`EpisodeVideo` records every episode of the env it wraps: the reset frame and one frame per
step, written as FOLDER/PREFIX-episode-K.mp4 when the episode ends, so a file never waits for a
later reset or a close and holds exactly steps + 1 frames.
"""
import os
from pathlib import Path

import gymnasium as gym
import numpy as np

from errors import UserError


def check_available():
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise UserError("--video needs imageio-ffmpeg: pip install -e \".[video]\"") from None


class EpisodeVideo(gym.Wrapper):
    def __init__(self, env, folder, prefix):
        super().__init__(env)
        self.folder, self.prefix = Path(folder), prefix
        self.fps = env.metadata.get("render_fps", 30)
        self.episode, self.frames = 0, []

    def reset(self, **kwargs):
        result = self.env.reset(**kwargs)
        self.frames = [self.env.render()]
        return result

    def step(self, action):
        result = self.env.step(action)
        self.frames.append(self.env.render())
        if result[2] or result[3]:
            self._write()
        return result

    def _write(self):
        import imageio_ffmpeg
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"{self.prefix}-episode-{self.episode}.mp4"
        tmp = path.with_suffix(".partial.mp4")
        height, width = self.frames[0].shape[:2]
        writer = imageio_ffmpeg.write_frames(str(tmp), (width, height), fps=self.fps,
                                             macro_block_size=1, output_params=["-vf",
                                             "pad=ceil(iw/2)*2:ceil(ih/2)*2"])
        writer.send(None)  # start the encoder
        for frame in self.frames:
            writer.send(np.ascontiguousarray(frame[..., :3], dtype=np.uint8))
        writer.close()
        os.replace(tmp, path)
        self.episode, self.frames = self.episode + 1, []
