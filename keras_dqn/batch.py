"""`Batch`: what a gradient step learns from, by name (SB3's ReplayBufferSamples, Dopamine's
replay elements): filled once where the agent samples its replay, and the compiled training
step's input signature is built from its fields."""
from typing import NamedTuple

import numpy as np


class Batch(NamedTuple):
    states: np.ndarray  # (B, *state)
    actions: np.ndarray  # (B,) int32
    rewards: np.ndarray  # (B,) float32: the reward, or the n-step return
    next_states: np.ndarray  # (B, *state): the state the target bootstraps from
    terminals: np.ndarray  # (B,) float32: 1 where the return ended at a terminal step
    discounts: np.ndarray  # (B,) float32: gamma^k for the k rewards summed
    shifts: np.ndarray  # (B, 4) int32: augment=shift's moves of s and s' (augmentation.py)
    weights: np.ndarray  # (B,) float32: replay=prioritized's importance-sampling weights
    intensities: np.ndarray  # (B, 2) float32: augment_intensity's factors of s and s'

    @classmethod
    def of(cls, parts, gamma, **named):
        """A Batch from the replay's (s, a, r, s', terminal[, discount]) arrays (the fields in
        their order) and any further field by name (shifts=..., weights=..., intensities=...; None
        is left out);
        each field left out gets its neutral value (NEUTRAL, the discount gamma)."""
        given = dict(zip(cls._fields, parts))
        given.update((name, value) for name, value in named.items() if value is not None)
        count = len(given["actions"])
        return cls(**{name: given[name] if name in given else
                      np.full((count, *FIELD_SHAPES.get(name, ())),
                              gamma if name == "discounts" else NEUTRAL[name], FIELD_DTYPES[name])
                      for name in cls._fields})

    def bursts(self, count, state_dtype):
        """The batch as `count` minibatches one after the other: each field (count, B/count,
        ...) in the dtype the compiled step takes."""
        dtypes = {**FIELD_DTYPES, "states": state_dtype, "next_states": state_dtype}
        return Batch(*(np.asarray(part, dtypes[name]).reshape(count, -1, *np.shape(part)[1:])
                       for name, part in zip(self._fields, self)))


# the dtype of each field but the states (the network's input dtype), a sample's shape where it
# is not a scalar, and the value of a field a batch leaves out (the discount: gamma)
FIELD_DTYPES = {"actions": np.int32, "rewards": np.float32, "terminals": np.float32,
                "discounts": np.float32, "shifts": np.int32, "weights": np.float32,
                "intensities": np.float32}
FIELD_SHAPES = {"shifts": (4,), "intensities": (2,)}
NEUTRAL = {"shifts": 0, "weights": 1.0, "intensities": 1.0}
