"""The named batch (keras_dqn/batch.py): filled once, by name, in the dtypes the compiled step
takes."""
import numpy as np
import pytest

from keras_dqn.batch import Batch


def replay_sample(count=4):
    rng = np.random.default_rng(0)
    return (rng.normal(size=(count, 3)).astype(np.float32), np.arange(count) % 2,
            np.ones(count, np.float32), rng.normal(size=(count, 3)).astype(np.float32),
            np.zeros(count, np.float32))


def test_a_one_step_sample_gets_the_neutral_fields():
    batch = Batch.of(replay_sample(), 0.9)
    assert batch.discounts == pytest.approx([0.9] * 4)
    assert not batch.shifts.any() and batch.shifts.shape == (4, 4)
    assert batch.weights == pytest.approx([1.0] * 4)


def test_an_n_step_sample_keeps_its_discounts_and_the_agent_adds_shifts_and_weights():
    discounts = np.array([0.9, 0.81, 0.729, 0.9], np.float32)
    shifts, weights = np.full((4, 4), 2, np.int32), np.array([1, 0.5, 0.25, 1], np.float32)
    batch = Batch.of((*replay_sample(), discounts), 0.9, shifts=shifts, weights=weights)
    assert batch.discounts is discounts and batch.shifts is shifts and batch.weights is weights


def test_bursts_split_every_field_into_minibatches_in_the_steps_dtypes():
    burst = Batch.of(replay_sample(), 0.9).bursts(2, np.float32)
    assert burst.states.shape == (2, 2, 3) and burst.shifts.shape == (2, 2, 4)
    assert burst.actions.dtype == np.int32 and burst.actions.tolist() == [[0, 1], [0, 1]]
    assert burst.weights.shape == (2, 2) and burst.terminals.dtype == np.float32


def test_the_network_trains_the_same_on_a_batch_and_on_the_theses_tuple():
    from keras_dqn.presets import preset
    from keras_dqn.network import DeepQNetwork

    def net():
        config = preset("cartpole").replace(hidden_units=(8,), seed=0)
        import keras
        keras.utils.set_random_seed(0)
        return DeepQNetwork(2, input_dimension=(3,), config=config, input_dtype="float32")
    sample = replay_sample()
    by_name, by_position = net(), net()
    assert by_name.train(Batch.of(sample, 0.99)) == pytest.approx(by_position.train(sample))
    for a, b in zip(by_name.model.get_weights(), by_position.model.get_weights()):
        np.testing.assert_array_equal(a, b)
