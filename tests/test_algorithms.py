"""Exact values, computed by hand, for each algorithm option: Double DQN, mellowmax without a
target network, n-step returns, MSE and Huber, Adam and RMSprop, gradient-norm clipping, the
fused training burst and the target-sync units.

The network is a 2-input MLP with one hidden layer of 2 units set to the identity (ReLU of a
positive state is the state), so Q(s) = s @ W + b with W and b chosen here."""
import numpy as np
import pytest

from keras_dqn.agent import Agent
from keras_dqn.presets import preset
from keras_dqn.network import DeepQNetwork
from keras_dqn.replay_memory import ReplayMemory
from tests.conftest import filled_agent

GAMMA = 0.9
ONLINE = np.array([[1.0, 0.0, 2.0], [0.0, 3.0, 1.0]])  # Q(s) = s @ W
TARGET = np.array([[0.5, 4.0, 0.0], [2.0, 0.0, 1.0]])


def tiny(online=ONLINE, target=TARGET, **changes):
    config = preset("cartpole").replace(**{"hidden_units": (2,), "double_dqn": False, **changes})
    net = DeepQNetwork(3, learning_rate=config.learning_rate, input_dimension=(2,),
                       batch_size=2, discount_factor=GAMMA, config=config, input_dtype="float32")
    for model, head in ((net.model, online), (net.target_model, target)):
        model.set_weights([np.eye(2), np.zeros(2), head, np.zeros(3)])
    net.set_weights(net.model.get_weights())
    return net


S = np.array([[1.0, 2.0], [3.0, 1.0]], np.float32)
NEXT = np.array([[2.0, 1.0], [1.0, 1.0]], np.float32)
ACTIONS = np.array([0, 2])
REWARDS = np.array([1.0, -1.0], np.float32)
TERMINALS = np.zeros(2, np.float32)


def targets(net, discounts=None):
    return net.targets(REWARDS, NEXT, TERMINALS, discounts).numpy()


def test_max_target_uses_the_target_network():
    # Q_target(NEXT) = [[3, 8, 1], [2.5, 4, 1]] -> max 8 and 4
    assert targets(tiny()) == pytest.approx([1 + GAMMA * 8, -1 + GAMMA * 4])


def test_double_dqn_values_the_online_argmax_with_the_target_network():
    # Q_online(NEXT) = [[2, 3, 5], [1, 3, 3]]: argmax 2 and 1 (first of the tie);
    # Q_target there: 1 and 4
    assert targets(tiny(double_dqn=True)) == pytest.approx([1 + GAMMA * 1, -1 + GAMMA * 4])


def test_mellowmax_without_target_network_uses_the_online_net():
    net = tiny(operator="mellowmax", mellowmax_omega=2.0, target_network=False)
    online_next = NEXT @ ONLINE  # [[2, 3, 5], [1, 3, 3]]
    mellow = np.log(np.mean(np.exp(2.0 * online_next), axis=1)) / 2.0
    assert targets(net) == pytest.approx(REWARDS + GAMMA * mellow, rel=1e-5)
    assert mellow[0] < online_next[0].max()  # a softened max


def test_n_step_discounts_replace_gamma_in_the_target():
    discounts = np.array([GAMMA ** 3, GAMMA ** 2], np.float32)
    assert targets(tiny(), discounts) == pytest.approx([1 + GAMMA ** 3 * 8, -1 + GAMMA ** 2 * 4])


def first_loss(net):
    batch = (S, ACTIONS, REWARDS, NEXT, TERMINALS)
    return net.train(batch)


def test_mse_and_huber_losses():
    # q = Q_online(S)[a]: S[0] @ W[:, 0] = 1, S[1] @ W[:, 2] = 7; y = 8.2 and 2.6
    errors = np.array([8.2 - 1.0, 2.6 - 7.0])
    assert first_loss(tiny(loss="mse")) == pytest.approx(np.mean(errors ** 2), rel=1e-5)
    huber = np.where(np.abs(errors) <= 1, 0.5 * errors ** 2, np.abs(errors) - 0.5)
    assert first_loss(tiny(loss="huber")) == pytest.approx(np.mean(huber), rel=1e-5)


def head_after_one_step(**changes):
    net = tiny(learning_rate=0.01, **changes)
    first_loss(net)
    return net.model.get_weights()[2]


def head_gradient():
    """d mean((y - q)^2) / dW for the MSE loss: -(y - q) * s for the taken action's column."""
    grad = np.zeros((2, 3))
    grad[:, 0] += -(8.2 - 1.0) * S[0]
    grad[:, 2] += -(2.6 - 7.0) * S[1]
    return grad


def test_adam_first_step_moves_each_weight_by_the_learning_rate():
    step = head_after_one_step(optimizer="adam") - ONLINE
    # Adam's first update is lr * g / (|g| + eps): the sign of the gradient times lr
    assert step == pytest.approx(-0.01 * np.sign(head_gradient()), abs=1e-6)


def test_rmsprop_first_step():
    step = head_after_one_step(optimizer="rmsprop") - ONLINE
    grad = head_gradient()
    # velocity = 0.1 g^2 (rho 0.9): update lr * g / sqrt(0.1 g^2 + eps)
    expected = -0.01 * grad / (np.sqrt(0.1 * grad ** 2) + 1e-7)
    assert step == pytest.approx(expected, abs=1e-5)


@pytest.mark.parametrize("optimizer", ["adam", "rmsprop"])
def test_optimizer_epsilon_is_the_denominators_constant(optimizer):
    step = head_after_one_step(optimizer=optimizer, optimizer_epsilon=0.1) - ONLINE
    grad = head_gradient()
    if optimizer == "adam":  # Keras's is the paper's epsilon-hat: / sqrt(1 - beta_2^t) here
        expected = -0.01 * grad / (np.abs(grad) + 0.1 / np.sqrt(1 - 0.999))
    else:
        expected = -0.01 * grad / np.sqrt(0.1 * grad ** 2 + 0.1)  # Keras's: under the root
    assert step == pytest.approx(expected, abs=1e-6)


def test_a_target_synced_every_training_step_is_the_online_net():
    """target_update_every=1 values next states with the online net (no copy is made) and
    trains exactly as a separate target synced after every step; a checkpoint saves it."""
    online = tiny(target_update_every=1)
    assert targets(online) == pytest.approx([1 + GAMMA * 5, -1 + GAMMA * 3])  # online max
    rng = np.random.default_rng(0)
    batch = [rng.uniform(0, 1, (6, 2)).astype(np.float32), rng.integers(0, 3, 6),
             rng.normal(size=6).astype(np.float32), rng.uniform(0, 1, (6, 2)).astype(np.float32),
             np.zeros(6, np.float32)]
    copied = tiny(target_update_every=1)
    copied.target_is_online = False  # the separate target, synced in the graph every step
    copied.update_target()  # as a new network starts (tiny() set it apart)
    assert online.train(batch, 3) == pytest.approx(copied.train(batch, 3), rel=1e-5)
    for a, b, c in zip(online.model.get_weights(), copied.model.get_weights(),
                       online.target_weights()):
        assert a == pytest.approx(b, abs=1e-6) and np.array_equal(a, c)


def test_gradient_norm_clipping_scales_the_gradient():
    net = tiny(learning_rate=0.01, optimizer="rmsprop", grad_clip_norm=1.0)
    first_loss(net)
    grad = head_gradient()  # every kernel's and bias's gradient is part of the global norm
    hidden, hidden_bias, head_bias = np.zeros((2, 2)), np.zeros(2), np.zeros(3)
    for s, a, error in ((S[0], 0, 8.2 - 1.0), (S[1], 2, 2.6 - 7.0)):
        hidden += np.outer(s, -error * ONLINE[:, a])  # identity hidden layer, ReLU active
        hidden_bias += -error * ONLINE[:, a]
        head_bias[a] += -error
    norm = np.sqrt(sum((g ** 2).sum() for g in (grad, hidden, hidden_bias, head_bias)))
    velocity = [v.numpy() for v in net.optimizer.variables if v.shape == (2, 3)][0]
    assert velocity == pytest.approx(0.1 * (grad / norm) ** 2, rel=1e-4)


@pytest.mark.parametrize("jit_compile", [False, True])
def test_a_fused_burst_equals_single_steps_with_the_target_synced_between(jit_compile):
    rng = np.random.default_rng(0)
    batches = [rng.uniform(0, 1, (3, 2, 2)).astype(np.float32), rng.integers(0, 3, (3, 2)),
               rng.normal(size=(3, 2)).astype(np.float32),
               rng.uniform(0, 1, (3, 2, 2)).astype(np.float32), np.zeros((3, 2), np.float32)]
    fused = tiny(optimizer="adam", jit_compile=jit_compile, target_update_every=2)
    single = tiny(optimizer="adam")
    losses = fused.train([part.reshape(6, *part.shape[2:]) for part in batches], 3)
    for k in range(3):
        loss = single.train([part[k] for part in batches])[0]
        assert loss == pytest.approx(losses[k], rel=1e-5)
        if k == 1:
            single.update_target()
    for a, b in zip(fused.model.get_weights() + fused.target_model.get_weights(),
                    single.model.get_weights() + single.target_model.get_weights()):
        assert a == pytest.approx(b, abs=1e-6)
    assert fused.predict(S) == pytest.approx(fused.model(S).numpy(), abs=1e-5)  # NumPy actor


def test_n_step_returns_across_an_episode_end_and_a_truncation():
    memory = ReplayMemory(16, (1,), np.float32, 1, np.random.default_rng(0), n_step=3, gamma=0.5)
    memory.start_episode(np.array([0.0]))
    for reward, frame, terminal in ((1, 1, False), (2, 2, False), (3, 3, True)):
        memory.add(0, reward, np.array([float(frame)]), terminal)
    memory.start_episode(np.array([10.0]))
    memory.add(0, 10, np.array([11.0]), False)
    memory.add(0, 20, np.array([12.0]), False, episode_end=True)  # truncated
    idx = np.array([0, 1, 2, 4, 5])  # slot 3 is episode 1's last frame, slot 6 episode 2's
    returns, next_idx, terminal, discounts = memory.n_step_returns(idx)
    assert returns == pytest.approx([1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3, 10 + 0.5 * 20, 20])
    assert terminal.tolist() == [True, True, True, False, False]
    assert memory.frames[next_idx, 0].tolist() == [3, 3, 3, 12, 12]  # never the next episode
    assert discounts[3:] == pytest.approx([0.25, 0.5])


def test_target_syncs_count_episodes_or_env_steps():
    config = preset("cartpole").replace(hidden_units=(4,), target_update_unit="episodes",
                                        target_update_every=2)
    agent = Agent(2, input_dimension=(4,), memory_size=64, batch_size=8,
                  config=config.replace(seed=0), frame_dtype=np.float32)

    def synced():
        return all(np.array_equal(a, b) for a, b in zip(agent.networks.model.get_weights(),
                                                        agent.networks.target_model.get_weights()))
    agent.networks.set_weights([w + 1 for w in agent.networks.model.get_weights()])
    agent.episode_ended(1)
    assert not synced()
    agent.episode_ended(2)
    assert synced()
    agent.config = agent.config.replace(target_update_unit="env_steps", target_update_every=3)
    agent.networks.set_weights([w + 1 for w in agent.networks.model.get_weights()])
    agent.count_step(), agent.count_step()
    assert not synced()
    agent.count_step()
    assert synced()


def test_torch_initializer_draws_kernels_and_biases_within_one_over_sqrt_fan_in():
    config = preset("cartpole").replace(hidden_units=(64,), initializer="torch")
    net = DeepQNetwork(3, input_dimension=(4,), config=config, input_dtype="float32")
    kernel, bias, head, head_bias = net.model.get_weights()
    assert np.abs(kernel).max() <= 0.5 and np.abs(kernel).max() > 0.4  # 1/sqrt(4)
    assert np.abs(bias).max() <= 0.5 and np.count_nonzero(bias) == 64  # not zeros
    assert np.abs(head).max() <= 1 / 8 and np.abs(head_bias).max() <= 1 / 8  # 1/sqrt(64)


def test_gradient_steps_none_trains_as_many_steps_as_train_every():
    config = preset("cartpole").replace(hidden_units=(4,), train_every=4, gradient_steps=None,
                                        learn_start=8, seed=0)
    agent = Agent(2, input_dimension=(4,), memory_size=64, batch_size=8, config=config,
                  frame_dtype=np.float32)
    due = []
    for step in range(16):
        state = np.full(4, step, np.float32)
        agent.store_transition(state, 0, 1.0, state + 1, False)
        agent.count_step()
        due.append(agent.gradient_steps_due())
    assert due == [0] * 7 + [4] + [0] * 3 + [4] + [0] * 3 + [4]


def cnn_network(**changes):
    config = preset("atari100k").replace(
        frame_size=36, frame_stack=2, hidden_units=(16,), batch_size=4, memory_size=64,
        learn_start=8, seed=0, precision="float32", learner_thread=False, **changes)
    return DeepQNetwork(3, config=config)


def cnn_batch(rng, count=4):
    states = rng.integers(0, 256, size=(2 * count, 2, 36, 36), dtype=np.uint8)
    return (states[:count], rng.integers(0, 3, count), rng.standard_normal(count).astype(
        np.float32), states[count:], np.zeros(count, np.float32))


def slots(net, layer):
    return [net.optimizer._momentums[net.optimizer._get_variable_index(v)].numpy()
            for v in (layer.kernel, layer.bias)]


def test_a_reset_redraws_the_last_layers_and_zeroes_only_their_moments():
    net = cnn_network(augment="none")
    net.train(cnn_batch(np.random.default_rng(0)))
    layers = {layer.name: layer for layer in net.model.layers if layer.weights}
    before = {name: layer.get_weights() for name, layer in layers.items()}
    hidden = [layer for layer in layers.values() if type(layer).__name__ == "Dense"][0]
    kept_moments = slots(net, hidden)
    assert sorted(net.reset_last_layers(1, seed=5)) == ["advantage", "value"]
    for name, layer in layers.items():
        same = all(np.array_equal(a, b) for a, b in zip(before[name], layer.get_weights()))
        assert same == (name not in ("value", "advantage")), name
    for name in ("value", "advantage"):
        assert not np.any(layers[name].bias.numpy())  # the bias initializer's zeros
        assert not any(np.any(m) for m in slots(net, layers[name]))
    assert all(np.array_equal(a, b) for a, b in zip(kept_moments, slots(net, hidden)))
    assert np.any(kept_moments[0])
    again = cnn_network(augment="none")
    again.reset_last_layers(1, seed=5)  # the same seed draws the same weights
    assert np.array_equal(again.model.get_layer("value").kernel.numpy(),
                          layers["value"].kernel.numpy())
    assert net.reset_last_layers(2, seed=6)[2:] == [hidden.name]
    assert net.predict(np.zeros((2, 36, 36), np.uint8)) == pytest.approx(
        net.model(np.zeros((1, 2, 36, 36), np.uint8)).numpy()[0], abs=1e-5)  # actor refreshed


def test_a_reset_gives_a_separate_target_the_same_fresh_layers():
    net = cnn_network(augment="none", target_update_every=100)
    net.train(cnn_batch(np.random.default_rng(0)))
    net.reset_last_layers(1, seed=5)
    for layer, twin in zip(net.model.layers, net.target_model.layers):
        if layer.weights:
            same = all(np.array_equal(a, b) for a, b in zip(layer.get_weights(),
                                                            twin.get_weights()))
            assert same == (layer.name in ("value", "advantage")), layer.name


def test_shrink_and_perturb_moves_the_other_layers_halfway_to_a_fresh_draw():
    """reset_shrink=0.5: each layer outside the reset is 0.5 * itself + 0.5 * a fresh draw of
    its initializer (its moments kept), the reset layers are drawn afresh as before, and a
    separate target gets both."""
    net = cnn_network(augment="none", reset_shrink=0.5, target_update_every=100)
    net.train(cnn_batch(np.random.default_rng(0)))
    layers = {layer.name: layer for layer in net.model.layers if layer.weights}
    before = {name: layer.get_weights() for name, layer in layers.items()}
    hidden = [layer for layer in layers.values() if type(layer).__name__ == "Dense"][0]
    moments = slots(net, hidden)
    plain = cnn_network(augment="none", target_update_every=100)
    plain.model.set_weights(net.model.get_weights())
    plain.reset_last_layers(1, seed=5)
    assert sorted(net.reset_last_layers(1, seed=5)) == ["advantage", "value"]
    for name in ("value", "advantage"):  # as without shrinking: the same seed, the same draw
        assert all(np.array_equal(a, b) for a, b in zip(
            layers[name].get_weights(), plain.model.get_layer(name).get_weights()))
    for name, layer in layers.items():
        if name in ("value", "advantage"):
            continue
        kernel, bias = layer.get_weights()
        fresh = 2 * kernel - before[name][0]  # what was drawn, if it is halfway
        assert np.allclose(bias, 0.5 * before[name][1], atol=1e-7), name  # fresh bias: zeros
        assert not np.allclose(kernel, before[name][0]), name
        initializer = layer.kernel_initializer  # the draw: its spread, not the old weights'
        drawn = type(initializer).from_config(initializer.get_config())(kernel.shape).numpy()
        assert fresh.std() == pytest.approx(drawn.std(), rel=0.2), name
        assert abs(np.corrcoef(fresh.ravel(), before[name][0].ravel())[0, 1]) < 0.2, name
    assert all(np.array_equal(a, b) for a, b in zip(moments, slots(net, hidden)))
    for layer, twin in zip(net.model.layers, net.target_model.layers):
        assert all(np.array_equal(a, b) for a, b in zip(layer.get_weights(),
                                                        twin.get_weights())), layer.name


def test_weight_decay_shrinks_every_weight_by_the_learning_rate_times_it():
    """AdamW's decoupled decay: a step with weight_decay equals the step without it, less
    learning_rate * weight_decay * the weights before it."""
    decayed = cnn_network(augment="none", weight_decay=0.1, learning_rate=1e-3)
    plain = cnn_network(augment="none", learning_rate=1e-3)
    plain.model.set_weights(decayed.model.get_weights())
    before = decayed.model.get_weights()
    batch = cnn_batch(np.random.default_rng(0))
    decayed.train(batch)
    plain.train(batch)
    for start, with_it, without in zip(before, decayed.model.get_weights(),
                                       plain.model.get_weights()):
        np.testing.assert_allclose(with_it, without - 1e-3 * 0.1 * start, atol=2e-7)
    assert any(np.abs(1e-3 * 0.1 * w).max() > 1e-5 for w in before)  # a visible decay


@pytest.mark.parametrize("thread", [False, True])
def test_the_agent_resets_once_training_passes_each_multiple_of_reset_every(thread):
    """Also with the learner thread: a reset waits for the burst in flight, then redraws."""
    config = preset("cartpole").replace(hidden_units=(4,), reset_every=3, seed=0,
                                        learner_thread=thread)
    agent = filled_agent(config)
    reset_at, real = [], agent.networks.reset_last_layers
    agent.networks.reset_last_layers = lambda count, seed: (
        reset_at.append((agent.training_count, count, seed)), real(count, seed))[1]
    for times in (1, 1, 1, 2, 2, 1, 3):  # training counts 1 2 3 5 7 8 11
        agent.learn(times)
        if (agent.training_count, 1, agent.training_count) in reset_at:
            head = agent.networks.model.get_layer("q_values")
            assert agent.learner is None or agent.learner.running is None  # joined first
            assert not np.any(head.bias.numpy())  # just redrawn: nothing trained it since
    assert (agent.learner is not None) == thread
    assert reset_at == [(3, 1, 3), (7, 1, 7), (11, 1, 11)]


def test_reset_layers_beyond_the_network_is_refused_when_it_is_built():
    from keras_dqn.errors import UserError
    with pytest.raises(UserError, match="reset_layers=9: this network has 5 layers"):
        cnn_network(reset_every=100, reset_layers=9)
