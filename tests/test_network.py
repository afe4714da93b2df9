"""Exact values, computed by hand, for the target and the loss (the thesis's Q-table example,
figure 2.8: Q(1000, Right) <- 0 + 0.9 * max Q(0100, .) = 0 + 0.9 * 0.7 = 0.63)."""
import keras
import numpy as np
import pytest

from keras_dqn.presets import preset
from keras_dqn.network import DeepQNetwork, StepOptions

# Columns of the thesis's table 2.3 (actions Up, Down, Left, Right).
Q_1000 = [-0.1, 0.75, -0.34, 0.6]
Q_0100 = [-0.23, 0.4, 0.7, -0.23]


def constant_q_network(online_q, target_q, **changes):
    """A 1-input MLP whose output is the given Q vector for every state: hidden = relu(0*x+1),
    output kernel 0, output bias = the Q-values."""
    settings = {"hidden_units": (1,), "learning_rate": 1e-9, "double_dqn": False, **changes}
    config = preset("cartpole").replace(**settings)
    net = DeepQNetwork(4, learning_rate=config.learning_rate, input_dimension=(1,),
                       discount_factor=0.9,
                       config=config, input_dtype="float32")
    for model, q in ((net.model, online_q), (net.target_model, target_q)):
        model.set_weights([np.zeros((1, 1)), np.ones(1), np.zeros((1, 4)), np.array(q)])
    return net


def batch(reward=0.0, terminal=0.0, action=3):
    s = np.zeros((1, 1), np.float32)
    return (s, np.array([action]), np.array([reward], np.float32), s,
            np.array([terminal], np.float32))


def test_target_is_the_thesis_example():
    net = constant_q_network(Q_1000, Q_0100)
    _, _, rewards, next_states, terminals = batch()
    assert float(net.targets(rewards, next_states, terminals)[0]) == pytest.approx(0.63)


def test_terminal_target_is_the_reward():
    net = constant_q_network(Q_1000, Q_0100)
    _, _, rewards, next_states, terminals = batch(reward=1.0, terminal=1.0)
    assert float(net.targets(rewards, next_states, terminals)[0]) == pytest.approx(1.0)


def test_double_dqn_takes_the_online_argmax_and_the_target_value():
    # Online net prefers Down (0.75), the target values Down at 0.4: 0 + 0.9 * 0.4 = 0.36.
    net = constant_q_network(Q_1000, Q_0100, double_dqn=True)
    _, _, rewards, next_states, terminals = batch()
    assert float(net.targets(rewards, next_states, terminals)[0]) == pytest.approx(0.36)


@pytest.mark.parametrize("loss, expected", [("mse", (0.63 - 0.6) ** 2),
                                            ("huber", 0.5 * (0.63 - 0.6) ** 2)])
def test_train_returns_the_loss_of_the_taken_action(loss, expected):
    net = constant_q_network(Q_1000, Q_0100, loss=loss)
    assert net.train(batch(action=3)) == pytest.approx(expected, rel=1e-4)


def test_epochs_repeat_the_step_on_one_batch():
    """epochs=5 (thesis case B) is five gradient steps toward one fixed target: the same
    weights as five separate steps on that batch, which move further than one step."""
    one = constant_q_network(Q_1000, Q_0100, learning_rate=0.01, optimizer="adam", epochs=1)
    five = constant_q_network(Q_1000, Q_0100, learning_rate=0.01, optimizer="adam", epochs=5)
    one.train(batch(action=3))
    right_after_one = one.model.get_weights()[-1][3]  # Q(., Right): 0.6, its target 0.63
    for _ in range(4):
        one.train(batch(action=3))
    five.train(batch(action=3))
    for a, b in zip(one.model.get_weights(), five.model.get_weights()):
        assert a == pytest.approx(b, abs=1e-7)
    assert five.model.get_weights()[-1][3] - right_after_one > 0.005  # more than one step moved


def test_thesis_network_matches_figure_5_5():
    net = DeepQNetwork(9, input_dimension=(4, 84, 84), config=preset("thesis"))
    assert net.model.count_params() == 1_688_745
    assert net.model.input_shape == (None, 4, 84, 84)
    q = net.predict(np.zeros((4, 84, 84), np.uint8))
    assert q.shape == (9,) and q.dtype == np.float32


def test_target_sync_copies_the_weights():
    net = constant_q_network(Q_1000, Q_0100)
    net.update_target()
    for online, target in zip(net.model.get_weights(), net.target_model.get_weights()):
        assert np.array_equal(online, target)


def test_dueling_head_is_value_plus_centred_advantage():
    config = preset("cartpole").replace(hidden_units=(1,), dueling=True)
    net = DeepQNetwork(3, input_dimension=(1,), config=config, input_dtype="float32")
    net.model.get_layer("value").set_weights([np.zeros((1, 1)), np.array([2.0])])
    net.model.get_layer("advantage").set_weights([np.zeros((1, 3)), np.array([1.0, 2.0, 6.0])])
    net.set_weights(net.model.get_weights())  # the NumPy actor takes the new weights too
    # mean advantage 3: Q = 2 + (1-3, 2-3, 6-3) = (0, 1, 5), whatever the hidden layer gives.
    state = np.zeros((1, 1), np.float32)
    assert net.predict(state[0]) == pytest.approx([0.0, 1.0, 5.0])
    assert net.model(state).numpy()[0] == pytest.approx([0.0, 1.0, 5.0])


def test_load_path_loads_weights_as_the_thesis_constructor_does(tmp_path):
    config = preset("cartpole")
    saved = DeepQNetwork(2, input_dimension=(4,), config=config, input_dtype="float32")
    saved.model.save(tmp_path / "weights.h5")
    loaded = DeepQNetwork(2, input_dimension=(4,), config=config, input_dtype="float32",
                          load_path=tmp_path / "weights.h5")
    state = np.linspace(-1, 1, 4).astype(np.float32)
    assert np.array_equal(saved.predict(state), loaded.predict(state))
    assert np.allclose(loaded.target_model.predict(state[None], verbose=0)[0],
                       loaded.predict(state), rtol=1e-5, atol=1e-6)  # the target starts as a copy
    # (predict is the MLP's NumPy actor: equal to Keras's forward pass up to float rounding)


def test_a_mixed_bfloat16_train_step_computes_in_bfloat16_and_matches_float32():
    rng = np.random.default_rng(0)
    states = rng.integers(0, 256, (8, 4, 84, 84), dtype=np.uint8)
    sample = (states, rng.integers(0, 9, 8), rng.normal(size=8).astype(np.float32),
              rng.integers(0, 256, (8, 4, 84, 84), dtype=np.uint8), np.zeros(8, np.float32))
    full = DeepQNetwork(9, input_dimension=(4, 84, 84), config=preset("thesis").replace(seed=0))
    half = DeepQNetwork(9, input_dimension=(4, 84, 84),
                        config=preset("thesis").replace(precision="mixed_bfloat16"))
    try:
        half.set_weights(full.model.get_weights())
        half.target_model.set_weights(full.target_model.get_weights())
        conv = next(layer for layer in half.model.layers if "conv" in layer.name)
        assert conv.compute_dtype == "bfloat16" and conv.kernel.dtype == "float32"
        q_half, q_full = half.model(states).numpy(), full.model(states).numpy()  # Keras's
        if half.actor is not None:  # the NumPy actor acts in float32 (CPU-only)
            assert half.predict(states) == pytest.approx(full.predict(states), rel=1e-5)
        else:  # a GPU acts through the model's compiled mixed-precision forward pass, whose
            # fused kernels may round in bfloat16 (2^-8) elsewhere than the eager call
            assert np.abs(half.predict(states) - q_half).max() <= 1e-2 * np.abs(q_half).max() + 1e-3
        assert np.abs(q_half - q_full).max() < 0.02 * np.abs(q_full).max() + 1e-3
        before = half.model.get_weights()
        loss_half, loss_full = half.train(sample), full.train(sample)
        assert np.isfinite(loss_half) and loss_half == pytest.approx(loss_full, rel=0.05)
        moved = [not np.array_equal(a, b) for a, b in zip(before, half.model.get_weights())]
        assert all(moved)
    finally:
        import keras
        keras.mixed_precision.set_global_policy("float32")


@pytest.mark.parametrize("dueling", [True, False])
def test_under_mixed_bfloat16_the_q_head_computes_in_float32(dueling):
    """Issue 38, case 13: Q-values 0.005 apart near 5, where bfloat16's step is 1/32. A head
    in bfloat16 gave 3 distinct Q-values of 9; the float32 NumPy actor gives 9."""
    config = preset("cartpole").replace(hidden_units=(1,), dueling=dueling,
                                        precision="mixed_bfloat16")
    try:
        net = DeepQNetwork(9, input_dimension=(1,), config=config, input_dtype="float32")
        advantages = np.linspace(0.0, 0.04, 9)
        if dueling:
            net.model.get_layer("value").set_weights([np.zeros((1, 1)), np.array([5.0])])
            net.model.get_layer("advantage").set_weights([np.zeros((1, 9)), advantages])
            expected = 5.0 + advantages - advantages.mean()
        else:
            net.model.get_layer("q_values").set_weights([np.zeros((1, 9)), 5.0 + advantages])
            expected = 5.0 + advantages
        q = net.model(np.zeros((1, 1), np.float32))
        assert q.dtype == "float32"
        assert len(np.unique(q.numpy()[0])) == 9
        assert q.numpy()[0] == pytest.approx(expected, abs=1e-6)
    finally:
        keras.mixed_precision.set_global_policy("float32")


def test_the_nature_preset_steps_as_deepminds_rmsprop_and_the_thesis_as_keras_default():
    """DeepMind's DQN (Mnih et al. 2015; its Lua code) steps w += lr dw / sqrt(g2 - g^2 + 0.01)
    with g, g2 the 0.95-decayed averages of dw and dw^2 and dw summed over the 32 samples;
    Keras's centred RMSprop on the mean loss's gradient dw / 32 takes the same steps."""
    import tensorflow as tf
    config = preset("nature").replace(network="mlp", hidden_units=(3,), frame_stack=1,
                                      precision="float32")
    net = DeepQNetwork(2, input_dimension=(4,), config=config, input_dtype="float32")
    variables = net.model.trainable_variables
    start = [v.numpy().astype(np.float64) for v in variables]
    weights, g, g2 = [w.copy() for w in start], [0.0] * len(start), [0.0] * len(start)
    rng = np.random.default_rng(0)
    for _ in range(5):
        summed = [rng.normal(size=w.shape) for w in start]
        net.optimizer.apply([tf.constant(dw / 32, tf.float32) for dw in summed], variables)
        for i, dw in enumerate(summed):
            g[i], g2[i] = 0.95 * g[i] + 0.05 * dw, 0.95 * g2[i] + 0.05 * dw ** 2
            weights[i] -= 0.00025 * dw / np.sqrt(g2[i] - g[i] ** 2 + 0.01)
    for variable, w, w0 in zip(variables, weights, start):
        assert variable.numpy() - w0 == pytest.approx(w - w0, rel=1e-3, abs=1e-9)
    thesis = DeepQNetwork(2, input_dimension=(4,), config=preset("thesis").replace(
        network="mlp", frame_stack=1), input_dtype="float32").optimizer
    assert (thesis.rho, thesis.centered, thesis.epsilon) == (0.9, False, 1e-7)  # Keras's


def test_the_fused_optimizer_update_equals_keras_own():
    rng = np.random.default_rng(0)
    sample = (rng.normal(size=(16, 4)).astype(np.float32), rng.integers(0, 2, 16),
              rng.normal(size=16).astype(np.float32), rng.normal(size=(16, 4)).astype(np.float32),
              np.zeros(16, np.float32))
    weights = []
    for fused, optimizer in ((True, "rmsprop"), (False, "rmsprop"), (True, "adam"),
                             (False, "adam")):
        keras.utils.set_random_seed(0)
        config = preset("cartpole").replace(optimizer=optimizer, learning_rate=0.01)
        net = DeepQNetwork(2, input_dimension=(4,), config=config, input_dtype="float32",
                           options=StepOptions(fuse_update=fused))
        start = net.model.get_weights()
        for _ in range(3):
            net.train(sample)
        weights.append(net.model.get_weights())
        assert all(not np.allclose(a, b) for a, b in zip(weights[-1], start))  # it trained
    for fused, plain in ((weights[0], weights[1]), (weights[2], weights[3])):
        for a, b in zip(fused, plain):
            assert a == pytest.approx(b, abs=1e-6)


@pytest.mark.parametrize("preset_name", ["thesis", "car_racing_fast"])
def test_the_layers_before_the_first_conv_in_xla_train_as_keras_runs_them(preset_name):
    """The learner's split model (the transpose and scaling as one XLA kernel, the rest as it
    is) takes the same steps as the whole Keras model, Double DQN's next-state passes too."""
    from keras_dqn.network import split_at_first_conv
    rng = np.random.default_rng(0)
    if preset_name == "thesis":
        config, shape, builders = preset("thesis").replace(double_dqn=True), (4, 84, 84), None
    else:
        from keras_dqn import car_racing
        from keras_dqn.car_racing.settings import FAST
        config, shape = FAST.replace(precision="float32"), (3, 96, 96)
        builders = {"car_cnn": car_racing.car_cnn}
    sample = (rng.integers(0, 256, (8, *shape), dtype=np.uint8), rng.integers(0, 5, 8),
              rng.normal(size=8).astype(np.float32),
              rng.integers(0, 256, (8, *shape), dtype=np.uint8), np.zeros(8, np.float32))
    weights, losses = [], []
    for split in (True, False):
        keras.utils.set_random_seed(0)
        net = DeepQNetwork(5, input_dimension=shape, config=config.replace(seed=0),
                           builders=builders, options=StepOptions(xla_prefix=split))
        assert (net._online is not net.model) == split  # the learner's path is the split one
        _, body = split_at_first_conv(net.model)
        assert len(body.trainable_variables) == len(net.model.trainable_variables)
        start = net.model.get_weights()
        losses.append([net.train(sample) for _ in range(3)])
        weights.append(net.model.get_weights())
        assert all(not np.allclose(a, b) for a, b in zip(weights[-1], start))  # it trained
    np.testing.assert_allclose(np.ravel(losses[0]), np.ravel(losses[1]), rtol=1e-5)
    for a, b in zip(*weights):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)
