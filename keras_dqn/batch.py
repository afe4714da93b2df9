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

    @classmethod
    def of(cls, parts, gamma, shifts=None, weights=None):
        """A Batch from the replay's (s, a, r, s', terminal[, discount]) arrays (or a longer
        tuple in the fields' order), each field left out filled with its neutral value: the
        one-step discount gamma, no shift, weight 1."""
        parts = list(parts)
        count = len(parts[1])
        defaults = [np.full(count, gamma, np.float32), np.zeros((count, 4), np.int32),
                    np.ones(count, np.float32)]
        parts += defaults[len(parts) - 5:]
        if shifts is not None:
            parts[6] = shifts
        if weights is not None:
            parts[7] = weights
        return cls(*parts)

    def bursts(self, count, state_dtype):
        """The batch as `count` minibatches one after the other: each field (count, B/count,
        ...) in the dtype the compiled step takes."""
        dtypes = {**FIELD_DTYPES, "states": state_dtype, "next_states": state_dtype}
        return Batch(*(np.asarray(part, dtypes[name]).reshape(count, -1, *np.shape(part)[1:])
                       for name, part in zip(self._fields, self)))


# the dtype of each field but the states (the network's input dtype)
FIELD_DTYPES = {"actions": np.int32, "rewards": np.float32, "terminals": np.float32,
                "discounts": np.float32, "shifts": np.int32, "weights": np.float32}
