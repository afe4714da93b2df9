"""Report 003, appendix C: the small CarRacing network (`network=car_cnn`).

Conv 8 7x7/4 ReLU -> MaxPool 2x2/2 -> Conv 16 3x3/1 ReLU -> MaxPool 2x2/2 -> Flatten (400)
-> Dense 400 ReLU (hidden_units) -> the core's Q head; L2 (`l2_regularization`) on every
kernel, `dropout` after the dense layer (sessions 21-23). The pools pad ("same") so the shapes
are the report's: 23x23x8 -> 12x12x8 -> 10x10x16 -> 5x5x16 -> 400.
"""
from keras import layers

from keras_dqn.q_network import regularizer


def car_cnn(inputs, config):
    x = layers.Rescaling(1.0 / 255.0, name="scale")(inputs)  # uint8 in: scale first, as a
    x = layers.Permute((2, 3, 1), name="channels_last")(x)  # uint8 transpose is slow on CPU
    conv = dict(activation="relu", kernel_regularizer=regularizer(config))
    x = layers.Conv2D(8, 7, strides=4, name="conv1", **conv)(x)
    x = layers.MaxPooling2D(2, 2, padding="same", name="pool1")(x)
    x = layers.Conv2D(16, 3, strides=1, name="conv2", **conv)(x)
    x = layers.MaxPooling2D(2, 2, padding="same", name="pool2")(x)
    x = layers.Flatten(name="flatten")(x)
    for units in config.hidden_units:
        x = layers.Dense(units, **conv)(x)
        if config.dropout:
            x = layers.Dropout(config.dropout)(x)
    return x
