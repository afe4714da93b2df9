"""The thesis's frame preprocessing (figure 5.22): grey, crop, 84x84, uint8; and the frame stack."""
import numpy as np
from PIL import Image

# Rows kept of the 210-row ALE screen, by ALE game name: the thesis crops Ms. Pac-Man's score
# and lives bar below the maze (rows 172 and after). Other games keep the whole screen.
GAME_CROPS = {"ms_pacman": (0, 172)}


def preprocess(observation, size=84, crop=(0, None)):
    """An ALE screen (grey HxW or RGB HxWx3, uint8) to a size x size uint8 grey frame."""
    image = observation[crop[0]:crop[1]]
    picture = Image.fromarray(np.ascontiguousarray(image))  # "L" for grey, "RGB" for colour
    if picture.mode != "L":
        picture = picture.convert("L")
    return np.asarray(picture.resize((size, size), Image.BILINEAR), dtype=np.uint8)


def shift(current_stack, observation):
    """Drop the oldest frame of the stack and append the newest (thesis figure 5.39)."""
    return np.concatenate([current_stack[1:], observation[None]], axis=0)


class FramePipeline:
    """Env observation -> agent state: preprocess each observation, stack the last `history`.

    With history 1 the state is the frame itself (a classic-control vector, for example)."""

    def __init__(self, frame_fn, history, frame_shape, frame_dtype):
        self.frame_fn = frame_fn
        self.history = history
        self.frame_shape = tuple(frame_shape)
        self.frame_dtype = np.dtype(frame_dtype)
        self.state = None

    def copy(self):
        """A pipeline with the same processing and no state (for another env)."""
        return FramePipeline(self.frame_fn, self.history, self.frame_shape, self.frame_dtype)

    @property
    def state_shape(self):
        return self.frame_shape if self.history == 1 else (self.history, *self.frame_shape)

    def reset(self, observation):
        frame = self.frame_fn(observation)
        self.state = frame if self.history == 1 else np.stack([frame] * self.history)
        return self.state, frame

    def resume(self, state):
        """Go on from a saved state (a checkpoint's game in progress)."""
        self.state = np.array(state, dtype=self.frame_dtype)
        return self.state

    def step(self, observation):
        frame = self.frame_fn(observation)
        self.state = frame if self.history == 1 else shift(self.state, frame)
        return self.state, frame


def vector_frame(observation):
    return np.asarray(observation, dtype=np.float32)
