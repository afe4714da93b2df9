"""`NumpyPolicy`: the online network's forward pass in NumPy, for acting.

A compiled TensorFlow call costs its dispatch and per-op overhead: about 1.5-2 ms for the
thesis CNN at batch 1 on this CPU, of which the arithmetic is a few percent. The same layers
in NumPy (each convolution one matrix product over a strided view of its input) take about
0.5 ms. The policy reads a copy of the online weights, taken again on the first call after a
training burst or a weight load (`stale`), and computes in float32 from the float32 weights
(under mixed_bfloat16 those are the optimizer's master weights, so it acts on the same
network within bfloat16's rounding of what the model computes, up to about 2 % of the
Q-values, where a GPU run acts in bfloat16). It supports the layers the core's and the
plug-ins' builders use, checked once against the model; for any other layer or a mismatch
`for_model` returns None and the network acts through TensorFlow.
"""
import ctypes
import glob
import os

import numpy as np
from numpy.lib.stride_tricks import as_strided

BLAS_THREAD_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                       "openblas_set_num_threads64_", "openblas_set_num_threads")


def single_threaded_blas():
    """One BLAS thread for the actor's small products. OpenBLAS's helper threads spin after
    each product and, on a 2-core machine, starve the training step that follows: the Ms.
    Pac-Man loop ran at 81-91 steps/s with NumPy's default 2 threads, 103-137 with one (TF's
    forward pass instead: 106-116). Best effort: the OpenBLAS that NumPy's wheel bundles;
    elsewhere (another BLAS, or none found) nothing changes. Returns whether it was set."""
    folder = os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs")
    for path in glob.glob(os.path.join(folder, "*openblas*")):
        library = ctypes.CDLL(path)
        for name in BLAS_THREAD_SETTERS:
            if hasattr(library, name):
                getattr(library, name)(1)
                return True
    return False


class Unsupported(Exception):
    pass


def _activation(layer):
    name = getattr(layer.activation, "__name__", "")
    if name not in ("relu", "linear"):
        raise Unsupported(f"activation {name}")
    return (lambda x: np.maximum(x, 0.0)) if name == "relu" else (lambda x: x)


def convolve(x, kernel, bias, stride, padding="valid"):
    """A Conv2D on channels-last x: one product of the im2col patches and the kernel; 'same'
    first pads with zeros where TF does."""
    rows, cols, _, filters = kernel.shape
    if padding == "same":
        x = np.pad(x, ((0, 0), _conv_padding(x.shape[1], rows, stride),
                       _conv_padding(x.shape[2], cols, stride), (0, 0)))
    n, height, width, channels = x.shape
    out_h, out_w = (height - rows) // stride + 1, (width - cols) // stride + 1
    sn, sh, sw, sc = x.strides
    patches = as_strided(x, (n, out_h, out_w, rows, cols, channels),
                         (sn, sh * stride, sw * stride, sh, sw, sc), writeable=False)
    out = patches.reshape(n * out_h * out_w, -1) @ kernel.reshape(-1, filters) + bias
    return out.reshape(n, out_h, out_w, filters)


def _conv_padding(length, size, stride):
    """TF's 'same' padding of a convolution: (before, after), the odd one after."""
    total = max((-(-length // stride) - 1) * stride + size - length, 0)
    return total // 2, total - total // 2


def _same_padding(length, size):
    """TF's 'same' padding for pool = stride = size: (before, after), the odd one after."""
    total = max((-(-length // size) - 1) * size + size - length, 0)
    return total // 2, total - total // 2


def max_pool(x, size, padding):
    """MaxPooling2D with pool = stride = size; 'same' pads with -inf where TF pads."""
    n, height, width, channels = x.shape
    if padding == "same":
        x = np.pad(x, ((0, 0), _same_padding(height, size), _same_padding(width, size), (0, 0)),
                   constant_values=-np.inf)
    else:
        x = x[:, :height - height % size, :width - width % size]
    h, w = x.shape[1] // size, x.shape[2] // size
    return x.reshape(n, h, size, w, size, channels).max(axis=(2, 4))


def _weights(layer):
    return tuple(np.asarray(w.numpy(), dtype=np.float32) for w in (layer.kernel, layer.bias))


def _step(layer):
    """The NumPy step of one Keras layer: a function of x and the layer's weights."""
    kind = type(layer).__name__
    if kind in ("InputLayer", "Dropout"):
        return lambda x, w: x
    if kind == "Permute":
        dims = (0, *layer.dims)
        return lambda x, w: x.transpose(dims)
    if kind == "Reshape":
        shape = tuple(layer.target_shape)
        return lambda x, w: x.reshape(len(x), *shape)
    if kind == "Flatten" and layer.data_format == "channels_last":
        return lambda x, w: x.reshape(len(x), -1)
    if kind == "Rescaling":
        scale, offset = np.float32(layer.scale), np.float32(layer.offset)
        return lambda x, w: x.astype(np.float32) * scale + offset
    if kind == "Normalization" and not layer.invert and tuple(layer.axis) == (-1,):
        mean = np.asarray(layer.mean, np.float32).reshape(layer.input.shape[1:])
        deviation = np.maximum(np.sqrt(np.asarray(layer.variance, np.float64)), 1e-7)  # Keras's floor
        scale = (1.0 / deviation).astype(np.float32).reshape(mean.shape)
        return lambda x, w: (x.astype(np.float32) - mean) * scale
    if kind == "Dense" and layer.use_bias:
        act = _activation(layer)
        return lambda x, w: act(x @ w[0] + w[1])
    if kind == "Conv2D" and _plain_conv(layer):
        act, stride, padding = _activation(layer), layer.strides[0], layer.padding
        return lambda x, w: act(convolve(x, w[0], w[1], stride, padding))
    if kind == "MaxPooling2D" and _plain_pool(layer):
        size, padding = layer.pool_size[0], layer.padding
        return lambda x, w: max_pool(x, size, padding)
    raise Unsupported(kind)


def _plain_conv(layer):
    return (layer.padding in ("valid", "same") and layer.data_format == "channels_last"
            and layer.use_bias
            and tuple(layer.dilation_rate) == (1, 1) and layer.groups == 1
            and len(set(layer.strides)) == 1)


def _plain_pool(layer):
    return (layer.data_format == "channels_last" and len(set(layer.pool_size)) == 1
            and tuple(layer.strides) == tuple(layer.pool_size))


def _probe_states(model):
    shape, dtype = (3, *model.inputs[0].shape[1:]), model.inputs[0].dtype
    rng = np.random.default_rng(0)
    if "int" in str(dtype):
        return rng.integers(0, 256, shape).astype(dtype)
    return rng.normal(size=shape).astype(dtype)


class NumpyPolicy:
    """Q-values of a batch of states from the online model's layers, in NumPy."""

    def __init__(self, model, dueling):
        names = [layer.name for layer in model.layers]
        head = ["value", "advantage"] if dueling else ["q_values"]
        body = model.layers[:min(names.index(name) for name in head)]
        for previous, layer in zip(body, body[1:]):
            if layer.input is not previous.output:  # the steps run as one chain, in order
                raise Unsupported(f"{layer.name} is not fed by {previous.name}")
        self.steps = [(_step(layer), layer) for layer in body]
        self.head = [model.get_layer(name) for name in head]
        self.dueling = dueling
        self.stale = True

    @classmethod
    def for_model(cls, model, dueling):
        """The policy, or None where a layer has no NumPy step here or, checked once on random
        states, its Q-values are not the model's (within bfloat16's rounding under
        mixed_bfloat16, where the model computes in bfloat16 and the policy in float32)."""
        try:
            policy = cls(model, dueling)
        except (Unsupported, AttributeError, ValueError):  # (a layer called more than once)
            return None
        probe = _probe_states(model)
        expected, got = np.asarray(model(probe, training=False), np.float32), policy(probe)
        float32 = all(layer.compute_dtype == "float32" for layer in model.layers)
        tolerance = 1e-4 if float32 else 5e-2
        scale = float(np.abs(expected).max()) + 1e-3
        return policy if np.abs(got - expected).max() <= tolerance * scale else None

    def refresh(self):
        self.weights = [_weights(layer) if hasattr(layer, "kernel") else None
                        for _, layer in self.steps]
        self.head_weights = [_weights(layer) for layer in self.head]
        self.stale = False

    def __call__(self, states):
        if self.stale:
            self.refresh()
        x = np.asarray(states)
        for (step, _), weights in zip(self.steps, self.weights):
            x = step(x, weights)
        x = np.asarray(x, dtype=np.float32)
        if not self.dueling:
            kernel, bias = self.head_weights[0]
            return x @ kernel + bias
        (vk, vb), (ak, ab) = self.head_weights
        advantage = x @ ak + ab
        return (x @ vk + vb) + advantage - advantage.mean(axis=1, keepdims=True)
