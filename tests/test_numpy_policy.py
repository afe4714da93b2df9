"""The NumPy actor (numpy_policy.py) computes the online model's Q-values for each network the
presets build, follows the weights after training and loads, and steps aside for a layer it
has no NumPy step for. precision=auto picks bfloat16 only where the hardware has it."""
import keras
import numpy as np
import pytest
import tensorflow as tf

from keras_dqn import precision
from keras_dqn import numpy_policy
from keras_dqn.car_racing import car_cnn
from keras_dqn.car_racing.settings import PRESET as CAR
from keras_dqn.presets import preset
from keras_dqn.network import DeepQNetwork

RNG = np.random.default_rng(0)


def model_q(model, states):
    """The Keras model's own Q-values, to float32 rounding."""
    return pytest.approx(model(states).numpy(), rel=1e-5, abs=1e-5)


def randomized(net):
    """Random kernels and biases in every layer that has them (fresh ones have zero biases)."""
    for layer in net.model.layers:
        for weight in (getattr(layer, "kernel", None), getattr(layer, "bias", None)):
            if weight is not None:
                weight.assign(RNG.normal(scale=0.05, size=weight.shape).astype("float32"))
    net.weights_updated()
    return net


def frames(net, n=3):
    return RNG.integers(0, 256, (n, *net.input_dimension), dtype=np.uint8)


@pytest.mark.parametrize("dueling, padding", [(False, "valid"), (True, "valid"), (True, "same")])
def test_the_thesis_cnn_acts_in_numpy_as_the_model_computes(dueling, padding):
    config = preset("thesis").replace(frame_size=44, dueling=dueling, hidden_units=(32,),
                                      conv_padding=padding)
    net = randomized(DeepQNetwork(5, config=config))
    states = frames(net)
    assert net.actor is not None
    assert net.predict(states) == model_q(net.model, states)
    assert [net.predict(states[0])] == model_q(net.model, states[:1])  # one state


@pytest.mark.parametrize("changes", [{}, {"dropout": 0.5, "dueling": True}])
def test_the_car_cnn_with_its_same_padded_pools_acts_in_numpy(changes):
    net = randomized(DeepQNetwork(5, config=CAR.replace(hidden_units=(16,), **changes),
                                  builders={"car_cnn": car_cnn}))
    states = frames(net)
    assert net.actor is not None
    assert net.predict(states) == model_q(net.model, states)


def test_a_normalized_mlp_acts_in_numpy():
    net = randomized(DeepQNetwork(3, config=preset("mountain_car"), input_dimension=(2,),
                                  input_dtype="float32",
                                  observation_bounds=([-1.2, -0.07], [0.6, 0.07])))
    states = np.array([[-0.5, 0.01], [0.4, -0.06]], np.float32)
    assert net.actor is not None
    assert net.predict(states) == model_q(net.model, states)


def test_the_actor_follows_training_and_set_weights():
    config = preset("thesis").replace(frame_size=44, hidden_units=(16,), learning_rate=0.01)
    net = DeepQNetwork(4, config=config)
    states = frames(net, 8)
    before = net.predict(states)
    net.train((states, RNG.integers(0, 4, 8), np.ones(8, np.float32), states,
               np.zeros(8, np.float32)))
    assert not np.allclose(net.predict(states), before)
    assert net.predict(states) == model_q(net.model, states)
    other = DeepQNetwork(4, config=config.replace(seed=1))
    net.set_weights(other.model.get_weights())
    assert net.predict(states) == model_q(other.model, states)


@pytest.mark.parametrize("changes, options", [
    ({}, {}),  # the optimizer's update fused by XLA (the default)
    ({}, {"fuse_update": False}),  # Keras's own update: assign ops on each variable
    ({"jit_compile": True}, {}),  # the whole step in XLA
])
def test_the_actor_keeps_the_weights_it_read_while_training_writes_new_ones(changes, options):
    """What the actor read stays as it was through a train step until it refreshes: the
    learner thread trains while the loop acts on the weights from before the burst (seen
    failing with the actor reading the variables live)."""
    from keras_dqn.network import StepOptions
    config = preset("thesis").replace(frame_size=44, hidden_units=(16,), learning_rate=0.01,
                                      **changes)
    net = DeepQNetwork(4, config=config, options=StepOptions(**options))
    states = frames(net, 8)
    before, model_before = net.predict(states), net.model(states).numpy()
    batch = (states, RNG.integers(0, 4, 8), np.ones(8, np.float32), states,
             np.zeros(8, np.float32))
    net.train_burst(batch)  # the weights change; the actor is not told (the thread's case)
    assert not np.allclose(net.model(states).numpy(), model_before, rtol=1e-3)
    assert not net.actor.stale and np.array_equal(net.actor(states), before)


def test_same_padded_pools_pad_where_tensorflow_pads():
    x = RNG.normal(size=(2, 10, 7, 3)).astype(np.float32)
    for size in (2, 3, 4):
        pool = keras.layers.MaxPooling2D(size, size, padding="same")
        assert numpy_policy.max_pool(x, size, "same") == pytest.approx(pool(x).numpy())


def test_same_padded_convolutions_pad_where_tensorflow_pads():
    x = RNG.normal(size=(2, 11, 8, 3)).astype(np.float32)
    for size, stride in ((3, 1), (4, 2), (8, 4), (3, 2)):
        conv = keras.layers.Conv2D(5, size, strides=stride, padding="same")
        expected = conv(x).numpy()
        kernel, bias = (w.numpy() for w in (conv.kernel, conv.bias))
        assert numpy_policy.convolve(x, kernel, bias, stride, "same") == pytest.approx(
            expected, rel=1e-4, abs=1e-5)


def test_a_layer_without_a_numpy_step_acts_through_tensorflow():
    def padded_cnn(inputs, config):  # a tanh convolution has no NumPy step here
        x = keras.layers.Rescaling(1.0)(keras.layers.Reshape((*inputs.shape[1:], 1))(inputs))
        x = keras.layers.Conv2D(4, 3, padding="same", activation="tanh")(x)
        return keras.layers.Flatten()(x)
    config = preset("thesis").replace(frame_stack=1, frame_size=12, network="padded")
    net = DeepQNetwork(3, config=config, builders={"padded": padded_cnn})
    states = frames(net)
    assert net.actor is None
    assert net.predict(states) == pytest.approx(net.model(states).numpy(), rel=1e-5)


@pytest.mark.parametrize("flags, expected", [(set(), "float32"), ({"avx2"}, "float32"),
                                             ({"avx512_bf16"}, "mixed_bfloat16"),
                                             ({"amx_bf16", "avx2"}, "mixed_bfloat16")])
def test_auto_precision_follows_the_cpu_flags(monkeypatch, flags, expected):
    monkeypatch.setattr(precision, "cpu_flags", lambda: flags)
    monkeypatch.setattr(tf.config, "list_physical_devices", lambda kind=None: [])
    assert precision.compute_precision("auto") == expected
    assert precision.compute_precision("float32") == "float32"


def cpuinfo_flags():
    """Every processor's feature flags in /proc/cpuinfo, parsed here on their own: one set per
    processor block (a blank line ends one, its `flags` field the words after the colon);
    None where Linux has no /proc/cpuinfo."""
    try:
        with open("/proc/cpuinfo") as info:
            text = info.read()
    except OSError:
        return None
    sets = []
    for block in text.split("\n\n"):
        fields = dict(line.partition(":")[::2] for line in block.splitlines() if ":" in line)
        fields = {key.strip(): value for key, value in fields.items()}
        if "flags" in fields:
            sets.append(frozenset(fields["flags"].split()))
    return sets


def test_the_cpu_flags_are_read_from_linux():
    """The exact set this CPU lists, not a baseline any x86 has: a function that returned a
    fixed set, a few of the flags, another field (x86's `bugs` line) or no set fails; lscpu,
    where installed, lists the same (the first processor's). An ARM lists `Features`, which
    cpu_flags does not read: none there, so precision=auto keeps float32."""
    import shutil
    import subprocess
    import sys
    expected = cpuinfo_flags()
    if expected is None:
        assert precision.cpu_flags() == set()  # not Linux: none, so float32 is kept
        return
    flags = precision.cpu_flags()
    assert flags == (set(expected[0]) if expected else set())
    if sys.platform == "linux" and shutil.which("lscpu") and expected:
        listed = subprocess.run(["lscpu"], capture_output=True, text=True,
                                env={"LC_ALL": "C", "PATH": "/usr/bin:/bin"}).stdout
        lines = [line.split(":", 1)[1].split() for line in listed.splitlines()
                 if line.startswith("Flags:")]
        if lines:  # (a container's lscpu may print none)
            assert flags == set(lines[0])


def test_a_policy_that_disagrees_with_the_model_is_not_used(monkeypatch):
    monkeypatch.setattr(numpy_policy, "_activation", lambda layer: (lambda x: x))  # no ReLU
    net = DeepQNetwork(3, config=preset("thesis").replace(frame_size=44, hidden_units=(8,)))
    assert net.actor is None  # the one check against the model caught it
    states = frames(net)
    assert net.predict(states) == pytest.approx(net.model(states).numpy(), rel=1e-5)
