"""Building the Q-network: pure Keras, so a saved model loads without this project.

`build_q_network` stacks the state input (uint8 frames or float observations), an optional
normalization of the observation box, a body picked by the setting `network` (the thesis CNN,
an MLP, or a plug-in's builder), and the Q head (plain, or dueling). The learner's mechanics
(compiled steps, target sync, resets) are `network.py`'s.
"""
import keras
import numpy as np
from keras import layers


def thesis_cnn(inputs, config):
    """Figure 5.3-5.5: Conv 32 8x8/4, Conv 64 4x4/2, Conv 64 3x3/1, Dense 512 (ReLU)."""
    x = inputs
    if len(inputs.shape) == 4:  # the thesis's (frames, rows, cols): channels-last is faster on CPU
        x = layers.Permute((2, 3, 1), name="channels_last")(x)
    else:
        x = layers.Reshape((*inputs.shape[1:], 1), name="one_channel")(x)
    x = layers.Rescaling(1.0 / 255.0, name="scale")(x)
    init = keras.initializers.VarianceScaling(scale=2.0)
    for filters, kernel, stride in ((32, 8, 4), (64, 4, 2), (64, 3, 1)):
        x = layers.Conv2D(filters, kernel, strides=stride, activation="relu",
                          padding=config.conv_padding, kernel_initializer=init)(x)
    x = layers.Flatten()(x)
    for units in config.hidden_units:
        x = layers.Dense(units, activation="relu", kernel_initializer=init)(x)
    return x


def dense_initializers(config, fan_in):
    """initializer=torch draws kernel and bias from U(+-1/sqrt(fan_in)), PyTorch's nn.Linear
    default (what SB3's networks start from); glorot is Keras's default with zero biases."""
    if config.initializer != "torch":
        return {}
    bound = 1.0 / np.sqrt(fan_in)
    return {"kernel_initializer": keras.initializers.VarianceScaling(1 / 3, "fan_in", "uniform"),
            "bias_initializer": keras.initializers.RandomUniform(-bound, bound)}


def mlp(inputs, config):
    x = layers.Flatten()(inputs) if len(inputs.shape) > 2 else inputs
    for i, units in enumerate(config.hidden_units):
        x = layers.Dense(units, activation="relu", name=f"hidden_{i}",
                         **dense_initializers(config, x.shape[-1]))(x)
    return x


# builders `(inputs, config) -> last hidden tensor` by the setting `network`; a plug-in hands
# its own to DeepQNetwork (`builders`)
BUILDERS = {"thesis_cnn": thesis_cnn, "mlp": mlp}


def input_normalization(inputs, bounds):
    """A Normalization layer mapping the observation box [low, high] to [-1, 1], so the saved
    model takes raw observations (fixed mean and variance: no weights, no adapt())."""
    low, high = (np.asarray(b, dtype=np.float64).reshape(inputs.shape[1:]) for b in bounds)
    return layers.Normalization(mean=(low + high) / 2, variance=((high - low) / 2) ** 2,
                                name="normalize")(inputs)


def regularizer(config):
    return keras.regularizers.L2(config.l2_regularization) if config.l2_regularization else None


def q_head(x, total_action, config):
    """Q-values from the last hidden layer: plain, or dueling (Wang et al. 2016) built from
    standard layers only, so the saved model loads without this project's code. Every layer
    of the head is float32 under mixed_bfloat16 too: bfloat16's step near 5 is 1/32, which
    merged 9 Q-values 0.005 apart into 3 (issue 38, case 13)."""
    dense = dict(dtype="float32", kernel_regularizer=regularizer(config),
                 **dense_initializers(config, x.shape[-1]))
    if not config.dueling:
        return layers.Dense(total_action, name="q_values", **dense)(x)
    value = layers.Dense(1, name="value", **dense)(x)
    advantage = layers.Dense(total_action, name="advantage", **dense)(x)
    column = layers.Reshape((total_action, 1), dtype="float32")(advantage)
    mean_advantage = layers.GlobalAveragePooling1D(name="mean_advantage", dtype="float32")(column)
    centred = layers.Subtract(name="centred_advantage", dtype="float32")(
        [advantage, mean_advantage])
    return layers.Add(name="q_values", dtype="float32")([value, centred])


def build_q_network(input_dimension, input_dtype, total_action, config, builders=None,
                    observation_bounds=None):
    """The thesis's build_network (chapter 5.2) as a function: a keras.Model from a state of
    shape `input_dimension` to `total_action` Q-values; `builders` adds a plug-in's bodies."""
    inputs = keras.Input(tuple(input_dimension), dtype=input_dtype, name="state")
    x = inputs
    if config.normalize_inputs:
        x = input_normalization(inputs, observation_bounds)
    hidden = {**BUILDERS, **(builders or {})}[config.network](x, config)
    return keras.Model(inputs, q_head(hidden, total_action, config), name="deep_q_network")
