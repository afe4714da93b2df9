"""`DeepQNetwork`: the thesis's network class (chapter 5.2), done with compiled TensorFlow steps.

`train` is one `tf.function` for the whole minibatch (targets, loss, gradient step; repeated
`epochs` times on the same batch as in the thesis's case B) instead of the thesis's per-sample
`predict` loop and `model.fit`. `predict` is a compiled forward pass, never `model.predict`.
Frames enter the model as uint8; the scaling to [0, 1] is a layer of the saved model.
"""
import importlib

import keras
import numpy as np
import tensorflow as tf
from keras import layers

import hooks

NETWORKS = {}


def network_builder(name):
    """Registers a builder `(inputs, config) -> last hidden tensor` under `name` (the setting
    `network`). Other packages (car_racing) add their own networks this way."""
    def register(function):
        NETWORKS[name] = function
        return function
    return register


@network_builder("thesis_cnn")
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
        x = layers.Conv2D(filters, kernel, strides=stride, activation="relu", kernel_initializer=init)(x)
    x = layers.Flatten()(x)
    for units in config.hidden_units:
        x = layers.Dense(units, activation="relu", kernel_initializer=init)(x)
    return x


@network_builder("mlp")
def mlp(inputs, config):
    x = layers.Flatten()(inputs) if len(inputs.shape) > 2 else inputs
    for units in config.hidden_units:
        x = layers.Dense(units, activation="relu")(x)
    return x


def regularizer(config):
    return keras.regularizers.L2(config.l2_regularization) if config.l2_regularization else None


def q_head(x, total_action, config):
    """Q-values from the last hidden layer: plain, or dueling (Wang et al. 2016) built from
    standard layers only, so the saved model loads without this project's code."""
    dense = dict(dtype="float32", kernel_regularizer=regularizer(config))
    if not config.dueling:
        return layers.Dense(total_action, name="q_values", **dense)(x)
    value = layers.Dense(1, name="value", **dense)(x)
    advantage = layers.Dense(total_action, name="advantage", **dense)(x)
    mean_advantage = layers.GlobalAveragePooling1D(name="mean_advantage")(
        layers.Reshape((total_action, 1))(advantage))
    centred = layers.Subtract(name="centred_advantage")([advantage, mean_advantage])
    return layers.Add(name="q_values")([value, centred])


class DeepQNetwork:
    def __init__(self, total_action, learning_rate=0.00025, input_dimension=(4, 84, 84),
                 batch_size=32, discount_factor=0.99, load_path=None, config=None,
                 input_dtype="uint8"):
        from config import Config  # the thesis's keyword arguments win over the config's
        config = (config or Config()).replace(learning_rate=learning_rate, batch_size=batch_size,
                                              discount_factor=discount_factor)
        self.config = config
        self.total_action = int(total_action)
        self.learning_rate = learning_rate
        self.batch_size = batch_size
        self.discount_factor = discount_factor
        self.input_dimension = tuple(input_dimension)
        self.input_dtype = tf.as_dtype(input_dtype)
        self.load_path = load_path
        keras.mixed_precision.set_global_policy(config.precision)
        self.model = self.build_network()
        self.target_model = self.build_network()
        self.optimizer = self._make_optimizer()
        self.optimizer.build(self.model.trainable_variables)
        self.loss_fn = (keras.losses.Huber() if config.loss == "huber"
                        else keras.losses.MeanSquaredError())
        self._compile_functions()
        if load_path is not None:
            self.model.load_weights(load_path)
        self.update_target()

    def build_network(self):
        inputs = keras.Input(self.input_dimension, dtype=self.input_dtype.name, name="state")
        name = self.config.network
        if name not in NETWORKS and name in hooks.NETWORK_MODULES:
            importlib.import_module(hooks.NETWORK_MODULES[name])  # registers the builder
        hidden = NETWORKS[name](inputs, self.config)
        outputs = q_head(hidden, self.total_action, self.config)
        return keras.Model(inputs, outputs, name="deep_q_network")

    def _make_optimizer(self):
        schedule = self.config.learning_rate
        if self.config.lr_decay_steps:  # counted in training steps (the optimizer's iterations)
            schedule = keras.optimizers.schedules.ExponentialDecay(
                schedule, self.config.lr_decay_steps, self.config.lr_decay_rate)
        clip = {"global_clipnorm": self.config.grad_clip_norm} if self.config.grad_clip_norm else {}
        if self.config.optimizer == "adam":
            return keras.optimizers.Adam(schedule, **clip)
        return keras.optimizers.RMSprop(schedule, **clip)

    def _compile_functions(self):
        state_spec = tf.TensorSpec((None, *self.input_dimension), self.input_dtype)
        batch = [state_spec, tf.TensorSpec((None,), tf.int32), tf.TensorSpec((None,), tf.float32),
                 state_spec, tf.TensorSpec((None,), tf.float32)]
        self._train = tf.function(self._train_step, input_signature=batch)
        self._forward = tf.function(lambda s: self.model(s, training=False),
                                    input_signature=[state_spec])
        self._sync = tf.function(self._assign_target)

    def targets(self, rewards, next_states, terminals):
        """y = r + gamma * max_a' Q_target(s', a') * (1 - terminal); with Double DQN the action
        is the online network's argmax and its value the target network's."""
        next_target = self.target_model(next_states, training=False)
        if self.config.double_dqn:
            best = tf.argmax(self.model(next_states, training=False), axis=1, output_type=tf.int32)
            next_value = tf.gather(next_target, best, batch_dims=1)
        else:
            next_value = tf.reduce_max(next_target, axis=1)
        return rewards + self.discount_factor * (1.0 - terminals) * next_value

    def _train_step(self, states, actions, rewards, next_states, terminals):
        y = tf.stop_gradient(self.targets(rewards, next_states, terminals))
        loss = tf.constant(0.0)
        for _ in tf.range(self.config.epochs):
            with tf.GradientTape() as tape:
                q = tf.gather(self.model(states, training=True), actions, batch_dims=1)
                loss = self.loss_fn(y, q)
                regular = self.model.losses
                total = loss + tf.add_n(regular) if regular else loss
            grads = tape.gradient(total, self.model.trainable_variables)
            self.optimizer.apply(grads, self.model.trainable_variables)
        return loss

    def _assign_target(self):
        for target, online in zip(self.target_model.variables, self.model.variables):
            target.assign(online)

    def train(self, batch, target=None):
        """One compiled gradient step (or `epochs` of them) on a sampled minibatch.
        `batch` is (states, actions, rewards, next_states, terminals); `target` is accepted for
        the thesis's signature and must be this network's target model."""
        if target is not None and target is not self.target_model:
            raise ValueError("train() uses this network's own target_model")
        states, actions, rewards, next_states, terminals = batch
        return float(self._train(states, actions.astype(np.int32), rewards.astype(np.float32),
                                 next_states, terminals.astype(np.float32)))

    def predict(self, state):
        """Q-values for one state (shape input_dimension) or a batch of them."""
        state = np.asarray(state)
        single = state.ndim == len(self.input_dimension)
        q = self._forward(state[None] if single else state).numpy()
        return q[0] if single else q

    def update_target(self):
        self._sync()
