"""DrQ's random shift (Kostrikov et al. 2021), inside the compiled train step: each sampled
state moved by up to `pad` pixels in each direction, the edge pixels repeated into the gap.
That equals padding by `pad` with the edge values (`padding_mode='replicate'`) and cropping
the old size at a random place, without building the padded batch. And the intensity jitter
Dopamine's DrQ adds after it (from SPR, Schwarzer et al. 2021): each state's pixels scaled by
one factor of its own."""
import numpy as np
import tensorflow as tf


def draw_shifts(rng, count, pad):
    """`count` pairs of (row, column) moves for s and for s', each in [-pad, pad]: shape
    (count, 4), drawn from the agent's generator so a resumed run draws the same ones."""
    return rng.integers(-pad, pad + 1, size=(count, 4)).astype(np.int32)


def draw_intensities(rng, count, scale):
    """`count` pairs of factors for s and for s', each 1 + scale * clip(N(0, 1), -2, 2):
    shape (count, 2), from the agent's generator like the shifts."""
    noise = np.clip(rng.standard_normal((count, 2)), -2.0, 2.0)
    return (1.0 + scale * noise).astype(np.float32)


def shift(states, moves):
    """`states` (batch, ..., rows, cols) moved by `moves` (batch, 2) = (rows, cols): pixel
    (y, x) of the result is the input's (y + dy, x + dx), clamped to the frame. One gather
    over each state's flattened pixels: its indices are data, so XLA compiles it once (a
    slice at a drawn offset would be recompiled for every draw)."""
    rows, cols = states.shape[-2], states.shape[-1]
    row = tf.clip_by_value(tf.range(rows)[None] + moves[:, :1], 0, rows - 1)
    col = tf.clip_by_value(tf.range(cols)[None] + moves[:, 1:], 0, cols - 1)
    pixel = tf.reshape(row[:, :, None] * cols + col[:, None, :], (-1, rows * cols))
    flat = tf.reshape(states, (tf.shape(states)[0], -1, rows * cols))
    return tf.reshape(tf.gather(flat, pixel, axis=2, batch_dims=1), tf.shape(states))
