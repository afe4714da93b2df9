"""augment=shift (augmentation.py): DrQ's random shift inside the compiled train step."""
import keras
import numpy as np
import pytest

from keras_dqn import augmentation
from keras_dqn.presets import preset
from keras_dqn.errors import UserError
from keras_dqn.network import DeepQNetwork

PAD = 4


def small(**changes):
    return preset("atari100k").replace(
        frame_size=36, frame_stack=2, hidden_units=(16,), batch_size=4, memory_size=64,
        learn_start=8, seed=0, precision="float32", learner_thread=False, **changes)


def edge_padded_crop(states, moves):
    """The reference: pad by PAD repeating the edge, crop the old size at PAD + move."""
    rows, cols = states.shape[-2:]
    widths = [(0, 0)] * (states.ndim - 2) + [(PAD, PAD), (PAD, PAD)]
    out = np.empty_like(states)
    for i, (dy, dx) in enumerate(moves):
        padded = np.pad(states[i], widths[1:], mode="edge")
        out[i] = padded[..., PAD + dy:PAD + dy + rows, PAD + dx:PAD + dx + cols]
    return out


def batch(rng, count, rows=36):
    states = rng.integers(0, 256, size=(count, 2, rows, rows), dtype=np.uint8)
    next_states = rng.integers(0, 256, size=(count, 2, rows, rows), dtype=np.uint8)
    return (states, rng.integers(0, 3, count), rng.standard_normal(count).astype(np.float32),
            next_states, np.zeros(count, np.float32))


def test_a_known_move_gives_the_edge_padded_crop():
    rng = np.random.default_rng(0)
    states = rng.integers(0, 256, size=(3, 2, 10, 12), dtype=np.uint8)
    moves = np.array([[2, -3], [0, 0], [-4, 4]], np.int32)
    shifted = augmentation.shift(states, moves).numpy()
    assert shifted.dtype == np.uint8
    np.testing.assert_array_equal(shifted, edge_padded_crop(states, moves))
    np.testing.assert_array_equal(shifted[1], states[1])  # no move: the frame itself
    # by hand: (y, x) of the result is the input's (y + dy, x + dx), clamped to the frame
    assert shifted[0, 1, 0, 0] == states[0, 1, 2, 0]
    assert shifted[0, 1, 5, 7] == states[0, 1, 7, 4]
    assert shifted[2, 0, 0, 11] == states[2, 0, 0, 11]


def test_the_train_step_shifts_s_and_s_prime_by_their_own_moves():
    """A step with augment=shift on (s, s', moves) equals a step without augmentation on the
    states moved beforehand in NumPy."""
    rng = np.random.default_rng(1)
    parts = batch(rng, 4)
    moves = augmentation.draw_shifts(rng, 4, PAD)
    moves[0] = (3, -2, -1, 4)
    shifted = DeepQNetwork(3, config=small(augment="shift"))
    plain = DeepQNetwork(3, config=small(augment="none"))
    plain.model.set_weights(shifted.model.get_weights())
    discounts = np.full(4, 0.99, np.float32)
    loss = shifted.train((*parts, discounts, moves))
    moved = (edge_padded_crop(parts[0], moves[:, :2]), *parts[1:3],
             edge_padded_crop(parts[3], moves[:, 2:]), parts[4])
    expected = plain.train(moved)
    np.testing.assert_allclose(loss, expected, rtol=1e-5)
    for a, b in zip(shifted.model.get_weights(), plain.model.get_weights()):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_the_intensity_jitter_scales_s_and_s_prime_by_their_own_factors():
    """augment_intensity multiplies the frames as the first conv takes them, s by the batch's
    first factor and s' by its second: the step's loss is the Huber loss between targets on
    the scaled s' and Q-values on the scaled s; factors of 1 are a step without it."""
    from keras_dqn import dqn
    rng = np.random.default_rng(5)
    states, actions, rewards, next_states, terminals = parts = batch(rng, 4)
    factors = augmentation.draw_intensities(rng, 4, 0.05)
    factors[0] = (1.1, 0.9)
    jittered = DeepQNetwork(3, config=small(augment="none", augment_intensity=0.05))
    plain = DeepQNetwork(3, config=small(augment="none"))
    plain.model.set_weights(jittered.model.get_weights())
    np.testing.assert_allclose(jittered._inputs(next_states, factors[:, 1]).numpy(),
                               plain._inputs(next_states).numpy()
                               * factors[:, 1, None, None, None], rtol=1e-6)
    discounts = np.full(4, 0.99, np.float32)
    y = jittered.targets(rewards, next_states, terminals, discounts, factors[:, 1])
    q = dqn.chosen_q(jittered._online(jittered._inputs(states, factors[:, 0])), actions)
    expected = float(jittered.loss_fn(y, q))
    assert expected != pytest.approx(float(plain.loss_fn(
        plain.targets(rewards, next_states, terminals, discounts),
        dqn.chosen_q(plain._online(plain._inputs(states)), actions))), rel=1e-4)
    fields = (*parts, discounts, np.zeros((4, 4), np.int32), np.ones(4, np.float32))
    assert float(jittered.train((*fields, factors))[0]) == pytest.approx(expected, rel=1e-5)
    neutral = DeepQNetwork(3, config=small(augment="none", augment_intensity=0.05))
    neutral.model.set_weights(plain.model.get_weights())
    np.testing.assert_allclose(neutral.train((*fields, np.ones((4, 2), np.float32))),
                               plain.train(parts), rtol=1e-6)


def test_the_intensity_factors_stay_within_two_standard_deviations():
    factors = augmentation.draw_intensities(np.random.default_rng(6), 10_000, 0.05)
    assert factors.shape == (10_000, 2) and factors.dtype == np.float32
    assert factors.min() >= 0.9 - 1e-6 and factors.max() <= 1.1 + 1e-6
    assert factors.std() == pytest.approx(0.05 * 0.98, rel=0.05)  # N(0, 1) clipped at 2
    assert (factors == np.float32(1.1)).any() and (factors == np.float32(0.9)).any()


def test_augment_none_is_the_identity_whatever_moves_are_given():
    rng = np.random.default_rng(2)
    parts = batch(rng, 4)
    moves = augmentation.draw_shifts(rng, 4, PAD)
    one, other = (DeepQNetwork(3, config=small(augment="none")) for _ in range(2))
    other.model.set_weights(one.model.get_weights())
    np.testing.assert_allclose(one.train((*parts, np.full(4, 0.99, np.float32), moves)),
                               other.train(parts), rtol=1e-6)


def test_the_saved_model_holds_no_augmentation(tmp_path):
    """The shift is in the train step only: the model a checkpoint saves is the same network
    with or without it, and plain Keras plays it unchanged."""
    shifted = DeepQNetwork(3, config=small(augment="shift"))
    plain = DeepQNetwork(3, config=small(augment="none"))
    assert [type(layer).__name__ for layer in shifted.model.layers] == \
        [type(layer).__name__ for layer in plain.model.layers]
    path = tmp_path / "model.h5"
    shifted.model.save(path)
    loaded = keras.models.load_model(path, compile=False)
    state = np.random.default_rng(3).integers(0, 256, (1, 2, 36, 36), dtype=np.uint8)
    np.testing.assert_allclose(loaded.predict(state, verbose=0), shifted.predict(state),
                               rtol=1e-5, atol=1e-6)


def test_the_agent_draws_the_moves_with_the_batch_from_its_generator():
    from keras_dqn.agent import Agent
    config = small(augment="shift", augment_pad=2, n_step=1)

    def filled():
        agent = Agent(3, config=config)
        frames = np.random.default_rng(4).integers(0, 256, (30, 2, 36, 36), dtype=np.uint8)
        for i in range(29):
            agent.store_transition(frames[i], i % 3, 1.0, frames[i + 1], False)
        return agent
    first, second = filled().sample_exp_batch(3), filled().sample_exp_batch(3)
    assert first.shifts.shape == (12, 4) and first.discounts == pytest.approx([0.99] * 12)
    assert first.shifts.min() >= -2 and first.shifts.max() <= 2 and np.abs(first.shifts).sum() > 0
    np.testing.assert_array_equal(first.shifts, second.shifts)
    np.testing.assert_allclose(first[5], np.full(12, 0.99, np.float32))  # n_step 1: gamma


def test_augment_on_vector_states_is_refused_in_one_line():
    config = preset("cartpole").replace(augment="shift")
    with pytest.raises(UserError, match="augment=shift moves image frames.*set augment=none"):
        DeepQNetwork(2, input_dimension=(4,), config=config, input_dtype="float32")
    with pytest.raises(UserError, match="are float32 of shape \\(2, 4\\)"):  # stacked vectors
        DeepQNetwork(2, input_dimension=(2, 4), config=config.replace(frame_stack=2),
                     input_dtype="float32")


def test_the_agent_draws_the_intensity_factors_only_when_they_are_on(monkeypatch):
    """On: drawn from the agent's generator. Off: the neutral factor and no draw, so a run
    without it draws what it drew before the setting existed."""
    from keras_dqn import agent as agent_module
    from keras_dqn.agent import Agent
    draws = []
    real = agent_module.draw_intensities
    monkeypatch.setattr(agent_module, "draw_intensities",
                        lambda *args: draws.append(args[1:]) or real(*args))

    def sampled(**changes):
        agent = Agent(3, config=small(n_step=1, **changes))
        frames = np.random.default_rng(4).integers(0, 256, (30, 2, 36, 36), dtype=np.uint8)
        for i in range(29):
            agent.store_transition(frames[i], i % 3, 1.0, frames[i + 1], False)
        return agent.sample_exp_batch(2)
    on, again, off = (sampled(augment_intensity=0.05), sampled(augment_intensity=0.05),
                      sampled())
    assert on.intensities.shape == (8, 2) and not np.allclose(on.intensities, 1.0)
    np.testing.assert_array_equal(on.intensities, again.intensities)  # the agent's generator
    assert np.all(off.intensities == 1.0) and draws == [(8, 0.05)] * 2
