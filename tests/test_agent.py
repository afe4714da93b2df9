import numpy as np
import pytest

from tests.conftest import make_agent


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
