import numpy as np
import pytest

from tests.conftest import filled_agent, make_agent


def test_epsilon_decays_linearly_to_its_floor(tiny_config):
    agent = make_agent(tiny_config.replace(epsilon=1.0, epsilon_decay=0.25, epsilon_min=0.1))
    values = []
    for _ in range(5):
        agent.count_step()
        values.append(agent.epsilon)
    assert np.allclose(values, [0.75, 0.5, 0.25, 0.1, 0.1])
    assert agent.epsilon_at(2) == 0.5  # a pure function of the step count


def test_epsilon_warmup_holds_the_start_value_then_decays_as_before(tiny_config):
    """Dopamine's schedule: epsilon 1 for the warm-up steps, then the same linear decay."""
    agent = make_agent(tiny_config.replace(epsilon=1.0, epsilon_decay=0.25, epsilon_min=0.1,
                                           epsilon_warmup=3))
    values = []
    for _ in range(8):
        agent.count_step()
        values.append(agent.epsilon)
    assert np.allclose(values, [1.0, 1.0, 1.0, 0.75, 0.5, 0.25, 0.1, 0.1])


def test_thesis_schedule_reaches_the_floor_after_a_million_steps(tiny_config):
    from keras_dqn.presets import preset
    thesis = preset("thesis")
    agent = make_agent(tiny_config.replace(epsilon=thesis.epsilon, epsilon_min=thesis.epsilon_min,
                                           epsilon_decay=thesis.epsilon_decay))
    assert agent.epsilon_at(500_000) == pytest.approx(0.55)
    assert agent.epsilon_at(999_000) > 0.1 and agent.epsilon_at(1_000_000) == pytest.approx(0.1)
    assert agent.epsilon_at(5_000_000) == 0.1
    agent.step_count = 999_999
    agent.count_step()  # the millionth step
    assert agent.epsilon == pytest.approx(0.1)


def test_max_q_breaks_ties_at_random(tiny_config):
    agent = make_agent(tiny_config)
    agent.networks.set_weights([np.zeros_like(w) for w in agent.networks.model.get_weights()])
    picks = {agent.max_q(np.zeros(4, np.float32)) for _ in range(50)}
    assert picks == {0, 1}


def test_testing_uses_epsilon_test(tiny_config):
    agent = make_agent(tiny_config.replace(epsilon_test=0.0))
    bias = np.array([0.0, 1.0])
    weights = agent.networks.model.get_weights()
    agent.networks.set_weights([np.zeros_like(w) for w in weights[:-1]] + [bias])
    agent.epsilon = 1.0
    assert all(agent.choose_action(np.zeros(4, np.float32), testing=True) == 1 for _ in range(30))
    assert {agent.choose_action(np.zeros(4, np.float32)) for _ in range(60)} == {0, 1}


def test_learn_counts_and_syncs_the_target(tiny_config):
    agent = make_agent(tiny_config.replace(target_update_every=2))
    for i in range(20):
        agent.store_transition(np.full(4, i, np.float32), 0, 1.0, np.full(4, i + 1, np.float32),
                               False)
    agent.learn()
    changed = any(not np.array_equal(a, b) for a, b in zip(
        agent.networks.model.get_weights(), agent.networks.target_model.get_weights()))
    agent.learn()
    synced = all(np.array_equal(a, b) for a, b in zip(
        agent.networks.model.get_weights(), agent.networks.target_model.get_weights()))
    assert agent.training_count == 2 and changed and synced


def test_tests_draw_from_their_own_generator(tiny_config):
    agent = make_agent(tiny_config.replace(epsilon_test=0.5))
    before = agent.rng.bit_generator.state
    for _ in range(20):
        agent.choose_action(np.zeros(4, np.float32), testing=True)
    assert agent.rng.bit_generator.state == before
    agent.choose_action(np.zeros(4, np.float32))
    assert agent.rng.bit_generator.state != before


def test_non_finite_q_values_stop_with_the_step(tiny_config):
    from keras_dqn.errors import TrainingError
    agent = make_agent(tiny_config.replace(epsilon_test=0.0))
    agent.networks.set_weights([np.full_like(w, np.nan) for w in agent.networks.model.get_weights()])
    agent.step_count = 1234
    with pytest.raises(TrainingError, match="non-finite Q-values .* at step 1,234"):
        agent.choose_action(np.zeros(4, np.float32), testing=True)


def test_the_annealed_horizon_falls_from_n_step_and_its_discount_rises_as_bbf_anneals():
    """BBF's schedule over anneal_steps training steps: n = 10 (3/10)^f rounded, 1 - gamma =
    0.03 (0.003/0.03)^f, f the fraction of them done; again from the start after each reset."""
    from keras_dqn.agent import Agent
    from keras_dqn.presets import preset
    config = preset("atari100k").replace(
        frame_size=36, frame_stack=2, hidden_units=(16,), batch_size=4, memory_size=64,
        learn_start=8, n_step=10, discount_factor=0.97, anneal_steps=100, anneal_n_step=3,
        anneal_discount=0.997, seed=0, precision="float32", learner_thread=False)
    agent = Agent(3, config=config)
    at = {}
    for trained in (0, 10, 50, 100, 400):
        agent.training_count = trained
        at[trained] = agent.horizon()
    assert at[0] == (10, pytest.approx(0.97)) and at[100] == at[400] == (3, pytest.approx(0.997))
    assert at[50] == (5, pytest.approx(1 - 0.03 * 0.1 ** 0.5))  # round(5.48)
    assert at[10] == (9, pytest.approx(1 - 0.03 * 0.1 ** 0.1))  # round(8.87), not int's 8
    agent = Agent(3, config=config.replace(reset_every=120))
    agent.training_count = 170  # 50 past the reset at 120
    assert agent.horizon() == at[50]
    assert Agent(3, config=config.replace(anneal_steps=0)).horizon() == (10, 0.97)
    frames = np.random.default_rng(4).integers(0, 256, (40, 2, 36, 36), dtype=np.uint8)
    for i in range(39):
        agent.store_transition(frames[i], i % 3, 1.0, frames[i + 1], False)
    agent.training_count = 120 + 100  # the anneal done: 3 rewards at most, gamma 0.997
    discounts = agent.sample_exp_batch(4).discounts
    assert set(np.round(discounts, 6)) == {np.float32(round(0.997 ** 3, 6))}
    agent.training_count = 120  # just reset: 10 rewards, gamma 0.97
    assert set(np.round(agent.sample_exp_batch(4).discounts, 6)) == {
        np.float32(round(0.97 ** 10, 6))}


def test_a_one_step_return_takes_the_annealed_discount_and_bad_anneals_are_refused():
    from keras_dqn.errors import UserError
    from keras_dqn.presets import preset
    config = preset("cartpole").replace(n_step=1, anneal_steps=10, anneal_n_step=1,
                                        discount_factor=0.97, anneal_discount=0.997, seed=0)
    agent = filled_agent(config)
    agent.training_count = 10
    assert agent.sample_exp_batch().discounts == pytest.approx([0.997] * 4)
    with pytest.raises(UserError, match="anneal_n_step=4 is above n_step=3"):
        config.replace(n_step=3, anneal_n_step=4).validate()
    with pytest.raises(UserError, match="0 at discount_factor=1.0: set it below 1"):
        config.replace(discount_factor=1.0).validate()
    config.replace(n_step=3, anneal_n_step=4, anneal_steps=0).validate()  # off: not checked
