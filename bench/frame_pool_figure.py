"""docs/atari100k_frame_pool.png: one Ms. Pac-Man agent frame with frame_pool 1, 2 and 4 (the
same seed and actions), to show the ghosts each one lets the agent see.

    python bench/frame_pool_figure.py
"""
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from keras_dqn.presets import preset  # noqa: E402
from keras_dqn.environment import make_gym_env  # noqa: E402


def frame(pool, steps=80):
    env, _ = make_gym_env(preset("atari100k").replace(frame_pool=pool))
    observation, _ = env.reset(seed=0)
    for step in range(steps):  # right, then left: out of the start, ghosts out of the pen
        observation, *_ = env.step(3 if step < steps // 2 else 2)
    env.close()
    return observation


def main(out=ROOT / "docs" / "atari100k_frame_pool.png"):
    panels = []
    for pool in (1, 2, 4):
        picture = Image.fromarray(np.asarray(frame(pool))).resize((320, 420), Image.NEAREST)
        ImageDraw.Draw(picture).text((8, 400), f"frame_pool={pool}", fill=255)
        panels.append(picture)
    sheet = Image.new("L", (3 * 320 + 20, 420))
    for i, picture in enumerate(panels):
        sheet.paste(picture, (i * 330, 0))
    sheet.save(out)
    print(out)


if __name__ == "__main__":
    main()
