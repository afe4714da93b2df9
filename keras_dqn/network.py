"""`DeepQNetwork`: the thesis's network class (chapter 5.2), done with compiled TensorFlow steps.

`train` is one `tf.function` for the whole minibatch (targets, loss, gradient step; repeated
`epochs` times on the same batch as in the thesis's case B) instead of the thesis's per-sample
`predict` loop and `model.fit`. `predict` is a compiled forward pass, never `model.predict`.
Frames enter the model as uint8; the scaling to [0, 1] is a layer of the saved model.
"""
from typing import NamedTuple

import keras
import numpy as np
import tensorflow as tf
from keras import layers

from keras_dqn import augmentation
from keras_dqn import dqn
from keras_dqn.batch import FIELD_DTYPES, FIELD_SHAPES, Batch
from keras_dqn.config import Config
from keras_dqn.errors import UserError
from keras_dqn.numpy_policy import NumpyPolicy, single_threaded_blas
from keras_dqn.precision import compute_precision, cpu_kernels
from keras_dqn.q_network import build_q_network


# layers that only move or scale the frames: the ones the learner may run in XLA
LAYOUT_LAYERS = (layers.InputLayer, layers.Permute, layers.Reshape, layers.Rescaling)


def split_at_first_conv(model):
    """(prefix, body) of `model` cut at the input of its first convolution, when only layout
    and scaling layers come before it; else None. The body shares the model's layers, so its
    weights and losses are the model's."""
    convs = [layer for layer in model.layers if isinstance(layer, layers.Conv2D)]
    if not convs:
        return None
    before = model.layers[:model.layers.index(convs[0])]
    if len(before) < 2 or not all(isinstance(layer, LAYOUT_LAYERS) for layer in before):
        return None
    try:
        return keras.Model(model.input, convs[0].input), keras.Model(convs[0].input, model.output)
    except ValueError:  # a branch that bypasses the first conv
        return None


class StepOptions(NamedTuple):
    """How the compiled step runs, never what it computes: each is on by default and
    bench/bench_learner.py measures it off."""
    fuse_update: bool = True  # the optimizer's update as one XLA kernel
    xla_prefix: bool = True  # the layers before the first conv as one XLA kernel
    call_traced: bool = True  # train bursts call the traced function with tensors


class DeepQNetwork:
    def __init__(self, total_action, learning_rate=None, input_dimension=None, batch_size=None,
                 discount_factor=None, load_path=None, config=None, input_dtype="uint8",
                 observation_bounds=None, builders=None, options=StepOptions()):
        """The thesis's arguments, each defaulting to `config`'s value; `builders` adds a
        plug-in's network builders to the core's (q_network.py)."""
        self.config = config = (config or Config()).given(
            learning_rate=learning_rate, batch_size=batch_size, discount_factor=discount_factor)
        self.total_action = int(total_action)
        self.input_dimension = tuple(input_dimension or config.input_dims)
        self.input_dtype = tf.as_dtype(input_dtype)
        self.observation_bounds = observation_bounds
        self.builders = builders
        self.options = options
        if config.augment != "none" and (self.input_dtype != tf.uint8
                                         or len(self.input_dimension) < 2):
            raise UserError(f"augment={config.augment} moves image frames; this env's states "
                            f"are {self.input_dtype.name} of shape {self.input_dimension}: set "
                            f"augment=none")
        if config.augment_intensity and self.input_dtype != tf.uint8:
            raise UserError(f"augment_intensity={config.augment_intensity} scales image frames; "
                            f"this env's states are {self.input_dtype.name}: set "
                            f"augment_intensity=0")
        # a target synced after every training step is the online net: one forward, no copies
        self.target_is_online = (config.target_network and config.target_update_every == 1
                                 and config.target_update_unit == "training_steps")
        self.precision = compute_precision(config.precision)
        self.cpu_kernels = cpu_kernels()
        keras.mixed_precision.set_global_policy(self.precision)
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
        self.actor = self._numpy_actor()
        if config.reset_every:
            self._layers_to_reset(config.reset_layers)  # a bad count fails now, not at a reset

    def build_network(self):
        return build_q_network(self.input_dimension, self.input_dtype.name, self.total_action,
                               self.config, self.builders, self.observation_bounds)

    def _make_optimizer(self):
        schedule = self.config.learning_rate
        if self.config.lr_decay_steps is not None:  # counted in training steps (the optimizer's iterations)
            schedule = keras.optimizers.schedules.ExponentialDecay(
                schedule, self.config.lr_decay_steps, self.config.lr_decay_rate)
        clip = {"global_clipnorm": self.config.grad_clip_norm} if self.config.grad_clip_norm else {}
        decay = {"weight_decay": self.config.weight_decay} if self.config.weight_decay else {}
        options = dict(epsilon=self.config.optimizer_epsilon, **clip, **decay)
        if self.config.optimizer == "adam":
            return keras.optimizers.Adam(schedule, **options)
        return keras.optimizers.RMSprop(schedule, rho=self.config.rmsprop_rho,
                                        centered=self.config.rmsprop_centered, **options)

    def _compile_functions(self):
        state = (None, None, *self.input_dimension)  # (bursts, batch, state...)
        self._burst = tf.function(self._train_burst, input_signature=self._burst_signature(),
                                  jit_compile=self.config.jit_compile)
        self._burst_traced = None
        self._forward = tf.function(lambda s: self.model(s, training=False),
                                    input_signature=[tf.TensorSpec(state[1:], self.input_dtype)])
        # TensorFlow's CPU transpose of a batch of stacked frames to channels-last is slow and
        # XLA's convolutions slower still: the learner runs the layers before the first conv
        # as one XLA kernel and the rest as they are (README, "The learner, lever by lever").
        self._prefix, self._online, self._target = self._learner_parts()
        self._sync = tf.function(self._assign_target)
        # The optimizer's update is a dozen elementwise passes over every weight; XLA fuses
        # them into one (1.5 ms of a 20 ms float32 CNN step here, 3.7 of 18 in bfloat16:
        # bench_learner.py). The convolutions stay outside XLA, whose CPU convolutions are
        # slow; with jit_compile the whole burst is XLA anyway.
        apply = lambda grads: self.optimizer.apply(grads, self.model.trainable_variables)
        fuse = self.options.fuse_update and not self.config.jit_compile
        self._apply = tf.function(apply, jit_compile=True) if fuse else apply
        # XLA makes the shift's gathers one kernel too (bench_learner.py --only atari100k)
        shift = lambda s, s2, moves: (augmentation.shift(s, moves[:, :2]),
                                      augmentation.shift(s2, moves[:, 2:]))
        self._shift = tf.function(shift, jit_compile=True) if fuse else shift

    def _burst_signature(self):
        """A Batch of K minibatches (every field (K, B, ...)), then sync_every and done."""
        shapes = {**FIELD_SHAPES, "states": self.input_dimension,
                  "next_states": self.input_dimension}
        dtypes = {**FIELD_DTYPES, "states": self.input_dtype, "next_states": self.input_dtype}
        fields = [tf.TensorSpec((None, None, *shapes.get(name, ())), dtypes[name])
                  for name in Batch._fields]
        return fields + [tf.TensorSpec((), tf.int64), tf.TensorSpec((), tf.int64)]

    def _learner_parts(self):
        """(prefix, online body, target body) of the learner's passes: the prefix, the same
        weightless layers in both nets, runs once per batch of states; augment_intensity
        scales its output, the frames as the first conv takes them."""
        in_xla = self.options.xla_prefix and not self.config.jit_compile  # jit: all is XLA
        split = in_xla or self.config.augment_intensity
        online = split_at_first_conv(self.model) if split else None
        if online is None:
            if self.config.augment_intensity:
                raise UserError(f"augment_intensity={self.config.augment_intensity} scales the "
                                f"frames before the first convolution, and this network has "
                                f"other layers before it: set augment_intensity=0")
            return (lambda s: s), self.model, self.target_model
        prefix, body = online
        run = lambda s: prefix(s, training=False)
        return (tf.function(run, jit_compile=True) if in_xla else run), body, \
            split_at_first_conv(self.target_model)[1]

    def _inputs(self, states, factors=None):
        """States as the body takes them (the prefix's layout and scaling), each multiplied
        by its intensity factor when augment_intensity is on."""
        states = self._prefix(states)
        if factors is None or not self.config.augment_intensity:
            return states
        factors = tf.reshape(factors, (-1,) + (1,) * (len(states.shape) - 1))
        return states * tf.cast(factors, states.dtype)

    def trace(self):
        """Trace the compiled training burst and forward pass now, not inside their first call
        (so a run's timers and its first steps measure the loop, not TensorFlow's tracing)."""
        self._burst_traced = self._burst.get_concrete_function()
        self._forward.get_concrete_function()

    def next_values(self, next_states, factors=None):
        """The operator over the next state's Q-values: max (with Double DQN: the online net's
        argmax, valued by the target net) or mellowmax, log(mean(exp(w q))) / w (Asadi and
        Littman 2017). target_network=False takes them from the online net (DeepMellow), and
        so does a target synced every training step, which holds the same weights."""
        separate = self.config.target_network and not self.target_is_online
        next_states = self._inputs(next_states, factors)
        online = self._online(next_states, training=False) if (
            self.config.double_dqn or not separate) else None
        next_q = self._target(next_states, training=False) if separate else online
        return dqn.next_value(next_q, online if self.config.double_dqn else None,
                              self.config.operator, self.config.mellowmax_omega)

    def targets(self, rewards, next_states, terminals, discounts=None, factors=None):
        """y = r + discount * next value * (1 - terminal). The discount is gamma, or gamma^k
        for an n-step return that ended after k steps; `factors`, augment_intensity's of s'."""
        discounts = self.config.discount_factor if discounts is None else discounts
        return dqn.td_target(rewards, discounts, terminals,
                             self.next_values(next_states, factors))

    def _gradient_steps(self, batch):
        """The targets of one minibatch (a Batch), then `epochs` gradient steps on it (thesis
        case B); returns the loss and the TD errors y - Q(s, a) of the last. augment=shift
        first moves s and s' by the batch's shifts (augmentation.py), augment_intensity then
        scales them by its factors; replay=prioritized weighs each sample's loss by its
        importance-sampling weight."""
        states, next_states = batch.states, batch.next_states
        if self.config.augment == "shift":
            states, next_states = self._shift(states, next_states, batch.shifts)
        factors = batch.intensities
        y = tf.stop_gradient(self.targets(batch.rewards, next_states, batch.terminals,
                                          batch.discounts, factors[:, 1]))
        loss, errors = tf.constant(0.0), tf.zeros_like(y)
        states = self._inputs(states, factors[:, 0])
        weights = batch.weights if self.config.replay == "prioritized" else None
        for _ in tf.range(self.config.epochs):
            with tf.GradientTape() as tape:
                q = dqn.chosen_q(self._online(states, training=True), batch.actions)
                loss = dqn.td_loss(self.loss_fn, y, q, weights)
                regular = self.model.losses
                total = loss + tf.add_n(regular) if regular else loss
            self._apply(tape.gradient(total, self.model.trainable_variables))
            errors = y - q
        return loss, errors

    def _train_burst(self, *inputs):
        """K minibatches (a Batch's fields, each (K, B, ...)), then sync_every and done, in one
        compiled call: flat tensors, so the traced call binds no structure. The target syncs
        inside the graph every `sync_every` training steps (0 = never), counted from `done`
        steps already taken. Returns the K losses and the (K, B) TD errors."""
        *fields, sync_every, done = inputs
        batch = Batch(*fields)
        count = tf.shape(batch.actions)[0]
        losses = tf.TensorArray(tf.float32, size=count)
        errors = tf.TensorArray(tf.float32, size=count)
        for k in tf.range(count):
            loss, error = self._gradient_steps(Batch(*(field[k] for field in batch)))
            losses, errors = losses.write(k, loss), errors.write(k, error)
            if sync_every > 0 and (done + tf.cast(k, tf.int64) + 1) % sync_every == 0:
                self._assign_target()
        return losses.stack(), errors.stack()

    def _assign_target(self):
        for target, online in zip(self.target_model.variables, self.model.variables):
            target.assign(online)

    def train(self, batch, minibatches=1, done=0):
        """Gradient steps in one compiled call: `batch` is a Batch (batch.py), or the thesis's
        (states, actions, rewards, next_states, terminals) with any of its further fields in
        their order, holding `minibatches` minibatches one after the other, trained in turn
        (each `epochs` times). When target_update_unit counts training steps, the
        target syncs inside the graph every target_update_every of them, counted from `done`
        already taken. Returns the losses, one per minibatch."""
        losses, _ = self.train_burst(batch, minibatches, done)
        self.weights_updated()
        return losses

    def train_burst(self, batch, minibatches=1, done=0):
        """`train` without telling the actor (the learner thread tells it when it joins);
        returns the losses and the TD errors, one row of them per minibatch."""
        if not isinstance(batch, Batch):
            batch = Batch.of(batch, self.config.discount_factor)
        bursts = batch.bursts(minibatches, self.input_dtype.as_numpy_dtype)
        counts = np.int64(self._sync_every()), np.int64(done)
        if self._burst_traced is None:
            self.trace()
        # The traced function called with tensors: tf.function's own binding and casting of
        # ten NumPy arguments cost as much as an MLP's step (bench_learner.py, "cartpole MLP")
        if self.options.call_traced:
            losses, errors = self._burst_traced(*map(tf.constant, (*bursts, *counts)))
        else:
            losses, errors = self._burst(*bursts, *counts)
        return losses.numpy(), errors.numpy()

    def _sync_every(self):
        config = self.config
        counts_training = config.target_network and config.target_update_unit == "training_steps"
        return config.target_update_every if counts_training and not self.target_is_online else 0

    def target_weights(self):
        """The target network's weights (the online net's when the target is synced every
        training step and so never copied)."""
        return (self.model if self.target_is_online else self.target_model).get_weights()

    def predict(self, state):
        """Q-values for one state (shape input_dimension) or a batch of them."""
        state = np.asarray(state)
        single = state.ndim == len(self.input_dimension)
        batch = state[None] if single else state
        q = self.actor(batch) if self.actor is not None else self._forward(batch).numpy()
        return q[0] if single else q

    def reset_last_layers(self, count, seed=None):
        """The primacy-bias reset (Nikishin et al. 2022): the last `count` layers drawn afresh
        from their initializers, their optimizer moments zeroed; with reset_shrink < 1 every
        other layer shrunk towards a fresh draw and perturbed by it (shrink and perturb, as
        SR-SPR and BBF do to their encoders; its moments kept). A separate target is given the
        same weights. Returns the reset layers' names."""
        rng = np.random.default_rng(seed)
        reset = self._layers_to_reset(count)
        shrink = self.config.reset_shrink
        shrunk = [layer for layer in self.model.layers if layer not in reset and _redrawable(
            layer)] if shrink < 1 else []
        for layer in reset + shrunk:
            for variable, initializer in ((layer.kernel, layer.kernel_initializer),
                                          (layer.bias, layer.bias_initializer)):
                settings = initializer.get_config()
                if "seed" in settings:  # a random one (Zeros has no seed)
                    settings["seed"] = int(rng.integers(2 ** 31))
                fresh = type(initializer).from_config(settings)(variable.shape, variable.dtype)
                if layer in reset:
                    variable.assign(fresh)
                    _zero_moments(self.optimizer, variable)
                else:
                    variable.assign(shrink * variable + (1.0 - shrink) * fresh)
        if self.config.target_network and not self.target_is_online:
            for layer, twin in zip(self.model.layers, self.target_model.layers):
                if layer in reset or layer in shrunk:
                    twin.set_weights(layer.get_weights())
        self.weights_updated()
        return [layer.name for layer in reset]

    def _layers_to_reset(self, count):
        """The last `count` layers with weights (the Q head, plain or dueling's two streams, as
        one), or a one-line error when the network has fewer or one cannot be drawn afresh."""
        weighted = [layer for layer in self.model.layers if layer.weights]
        head = [layer for layer in weighted if layer.name in ("q_values", "value", "advantage")]
        groups = [head] + [[layer] for layer in reversed(weighted) if layer not in head]
        if count > len(groups):
            raise UserError(f"reset_layers={count}: this network has {len(groups)} layers "
                            f"with weights; set reset_layers to at most {len(groups)}")
        chosen = [layer for group in groups[:count] for layer in group]
        for layer in chosen:
            if not _redrawable(layer):
                raise UserError(f"reset_layers={count} reaches layer {layer.name!r} "
                                f"({type(layer).__name__}), which a reset cannot redraw: "
                                f"set reset_layers lower")
        return chosen

    def update_target(self):
        self._sync()
        self.weights_changed = False

    def sync_if_changed(self):
        """update_target unless the online net is unchanged since the last sync (an env-step
        interval shorter than the training interval would copy the same weights again)."""
        if self.weights_changed:
            self.update_target()

    def set_weights(self, weights):
        """The online network's weights (and the NumPy actor's copy of them)."""
        self.model.set_weights(weights)
        self.weights_updated()

    def weights_updated(self):
        self.weights_changed = True
        if self.actor is not None:
            self.actor.stale = True

    def _numpy_actor(self):
        """Acting in NumPy (numpy_policy.py) on a CPU-only machine; on a GPU the compiled
        forward pass, which runs where the weights are."""
        if tf.config.list_physical_devices("GPU"):
            return None
        actor = NumpyPolicy.for_model(self.model, self.config.dueling)
        if actor is not None:
            single_threaded_blas()
        return actor


def _redrawable(layer):
    """A layer a reset can draw afresh: a kernel and a bias, each with its initializer."""
    return hasattr(layer, "kernel_initializer") and getattr(layer, "bias", None) is not None


def _zero_moments(optimizer, variable):
    """Zero what the optimizer keeps for `variable` (Adam's moments, RMSprop's average). Keras
    has no public handle on one variable's slots; these are its optimizers' own lists."""
    index = optimizer._get_variable_index(variable)
    for name in ("_momentums", "_velocities", "_average_gradients", "_velocity_hats"):
        slots = getattr(optimizer, name, None)
        if slots:
            slots[index].assign(tf.zeros_like(slots[index]))
