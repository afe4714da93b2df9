"""replay=prioritized (Schaul et al. 2016, proportional): the sum tree, priorities, sampling
probabilities and importance-sampling weights on small hand-computed cases, the weights in
the loss, and a stopped and resumed run that equals the uninterrupted one."""
import json

import numpy as np
import pytest

from keras_dqn import checkpoint
from keras_dqn.agent import Agent
from keras_dqn.errors import UserError
from keras_dqn.presets import preset
from keras_dqn.network import DeepQNetwork
from keras_dqn.replay_memory import PrioritizedReplayMemory
from keras_dqn.sum_tree import SumTree
from tests.conftest import run_main, started


def test_the_sum_tree_sums_and_finds_the_leaf_of_each_mass():
    tree = SumTree(5)  # 8 leaves, the last 3 never used
    tree.set(np.arange(5), [1.0, 0.0, 2.0, 0.0, 1.5])
    assert tree.total == 4.5 and tree.nodes[2] == 3.0 and tree.nodes[3] == 1.5
    masses = np.array([0.0, 0.999, 1.0, 2.999, 3.0, 4.4999])
    np.testing.assert_array_equal(tree.find(masses), [0, 0, 2, 2, 4, 4])
    assert tree.find(np.array([4.5]))[0] == 4  # the top end stays in the last leaf
    tree.set(np.array([2]), 0.5)  # an update recomputes every sum above it
    assert tree.total == 3.0 and tree.nodes[2] == 1.5


def memory(capacity=8, history=1, alpha=0.5, epsilon=0.25, seed=0):
    return PrioritizedReplayMemory(capacity, (2,), np.float32, history,
                                   np.random.default_rng(seed), alpha=alpha, epsilon=epsilon)


def filled(count, **kwargs):
    mem = memory(**kwargs)
    mem.start_episode(np.zeros(2, np.float32))
    for i in range(count):
        mem.add(i % 3, float(i), np.full(2, i + 1, np.float32), terminal=False)
    return mem


def test_priorities_probabilities_and_weights_of_a_hand_computed_case():
    mem = filled(4)
    # new transitions enter at the largest priority so far (1 at first): P = 1/4 each
    np.testing.assert_allclose(mem.probabilities([0, 1, 2, 3]), [0.25] * 4)
    assert mem.probabilities([4])[0] == 0  # the newest frame has no next one yet
    _, _, ticket = mem.sample_prioritized(4, beta=0.5)
    # p = (|delta| + 0.25) ** 0.5 gives 1, 2, 0.5, 3 for these TD errors
    by_slot = {0: 0.75, 1: -3.75, 2: 0.0, 3: 8.75}
    mem.update_priorities(ticket, [by_slot[int(i)] for i in ticket[0]])
    np.testing.assert_allclose(mem.tree.leaves([0, 1, 2, 3]), [1, 2, 0.5, 3])
    np.testing.assert_allclose(mem.probabilities([0, 1, 2, 3]), np.array([2, 4, 1, 6]) / 13)
    assert mem.max_priority == 3.0
    mem.add(0, 0.0, np.zeros(2, np.float32), terminal=False)  # slot 4 enters at 3
    np.testing.assert_allclose(mem.tree.leaves([4]), [3.0])
    # weights: (N P(i)) ** -beta over the batch's largest, N = 5 transitions, total 9.5
    batch, weights, (idx, _) = mem.sample_prioritized(64, beta=0.5)
    priorities = np.array([1, 2, 0.5, 3, 3])[idx]
    expected = (5 * priorities / 9.5) ** -0.5
    np.testing.assert_allclose(weights, expected / expected.max(), rtol=1e-6)
    assert set(idx.tolist()) == {0, 1, 2, 3, 4} and weights[idx == 2][0] == 1.0
    np.testing.assert_array_equal(batch[2], np.array([0, 1, 2, 3, 0], np.float32)[idx])


def test_draws_follow_the_probabilities():
    mem = filled(4)
    _, _, ticket = mem.sample_prioritized(4, beta=1.0)
    by_slot = {0: 0.75, 1: 3.75, 2: 0.0, 3: 8.75}
    mem.update_priorities(ticket, [by_slot[int(i)] for i in ticket[0]])
    draws = np.concatenate([mem.sample_prioritized(64, 1.0)[2][0] for _ in range(500)])
    frequencies = np.bincount(draws, minlength=5) / draws.size
    expected = np.array([2, 4, 1, 6, 0]) / 13
    sigma = np.sqrt(expected * (1 - expected) / draws.size)
    assert np.all(np.abs(frequencies - expected) <= 4 * sigma + 1e-12), frequencies


def test_slots_that_cannot_be_sampled_have_no_priority():
    mem = memory(capacity=6, history=3)
    mem.start_episode(np.zeros(2, np.float32))
    for i in range(3):
        mem.add(0, 1.0, np.full(2, i + 1, np.float32), terminal=i == 2)  # ends at slot 3
    mem.start_episode(np.full(2, 9, np.float32))  # slot 4
    mem.add(0, 1.0, np.full(2, 10, np.float32), terminal=False)  # slot 5
    mem.add(0, 1.0, np.full(2, 11, np.float32), terminal=False)  # wraps: slot 0 written
    # slot 0: no next frame yet; slots 1 and 2: their stacks would cross the cursor (at 1);
    # slot 3: an episode's last frame, never a start
    np.testing.assert_array_equal(mem.tree.leaves(np.arange(6)) > 0,
                                  [False, False, False, False, True, True])
    assert np.array_equal(mem._sampleable(np.arange(6)), mem.tree.leaves(np.arange(6)) > 0)


def test_a_slot_written_again_since_it_was_drawn_keeps_its_new_priority():
    mem = filled(7)  # slots 0..6 transitions, slot 7 the newest frame
    _, _, ticket = mem.sample_prioritized(64, beta=1.0)
    assert 0 in ticket[0]
    mem.add(0, 0.0, np.zeros(2, np.float32), terminal=False)  # slot 0 written again
    mem.update_priorities(ticket, np.full(ticket[0].size, 8.75))  # p = 3 for the others
    leaves = mem.tree.leaves(np.arange(8))
    assert leaves[0] == 0.0  # the new slot 0 has no next frame yet: not given p = 3
    np.testing.assert_allclose(leaves[np.unique(ticket[0][ticket[0] != 0])], 3.0)
    np.testing.assert_allclose(leaves[7], 1.0)  # the transition added before the update


def test_a_slot_whose_stack_now_crosses_the_cursor_is_not_given_a_priority_back():
    mem = memory(capacity=8, history=4)
    mem.start_episode(np.zeros(2, np.float32))
    for i in range(12):  # full, wrapped
        mem.add(0, 1.0, np.full(2, i + 1, np.float32), terminal=False)
    _, _, ticket = mem.sample_prioritized(64, beta=1.0)
    mem.add(0, 1.0, np.zeros(2, np.float32), terminal=False)  # the cursor moves on by one
    mem.update_priorities(ticket, np.full(ticket[0].size, 8.75))
    every = np.arange(8)
    np.testing.assert_array_equal(mem.tree.leaves(every) > 0, mem._sampleable(every))


def n_step_filled(count, n_step=3):
    mem = PrioritizedReplayMemory(16, (2,), np.float32, 1, np.random.default_rng(0), n_step,
                                  0.5, alpha=0.5, epsilon=0.25)
    mem.start_episode(np.zeros(2, np.float32))
    for i in range(count):
        mem.add(0, float(i), np.full(2, i + 1, np.float32), terminal=False)
    return mem


def test_the_newest_transitions_have_no_priority_until_their_n_steps_are_written():
    """New transitions enter at the largest priority, so the newest n - 1 of an open episode,
    whose returns would stop short at the write head, would be drawn most of all: they stay
    at 0 until their window is complete and then enter at the largest priority."""
    every = np.arange(16)
    mem = n_step_filled(2)
    with pytest.raises(ValueError, match="can be sampled yet"):
        mem.sample_prioritized(4, beta=0.5)
    for i in range(2, 5):
        mem.add(0, float(i), np.full(2, i + 1, np.float32), terminal=False)
    np.testing.assert_array_equal(mem.tree.leaves(every[:6]), [1, 1, 1, 0, 0, 0])
    _, _, ticket = mem.sample_prioritized(64, beta=0.5)
    assert set(ticket[0].tolist()) == {0, 1, 2}
    mem.update_priorities(ticket, np.full(64, 8.75))  # p = 3, the largest now
    mem.add(0, 5.0, np.full(2, 6, np.float32), terminal=False)  # slot 3 has its 3 steps
    np.testing.assert_array_equal(mem.tree.leaves(every[:7]), [3, 3, 3, 3, 0, 0, 0])
    # a lost life at slot 6 (terminal, the game goes on) ends the windows of 4 and 5 there
    mem.add(0, 6.0, np.full(2, 7, np.float32), terminal=True, episode_end=False)
    np.testing.assert_array_equal(mem.tree.leaves(every[:8]), [3] * 7 + [0])
    mem.add(0, 7.0, np.full(2, 8, np.float32), terminal=False)
    mem.add(0, 8.0, np.full(2, 9, np.float32), terminal=False)  # slots 7, 8 wait again
    np.testing.assert_array_equal(mem._sampleable(every), mem.tree.leaves(every) > 0)
    assert mem.tree.leaves([7, 8]).tolist() == [0, 0] and len(mem) == 7
    mem.abandon_episode()  # a resumed run starts a new game: they end at the newest frame
    np.testing.assert_array_equal(mem.tree.leaves(every[:10]), [3] * 9 + [0])


def test_a_resumed_memory_keeps_the_incomplete_ones_at_no_priority():
    mem = n_step_filled(5)
    saved = mem.state_dict()
    saved["priorities"] = np.where(np.arange(16) < 5, 1.0, 0.0)  # as an older run wrote it
    again = n_step_filled(0)
    again.load_state_dict(saved)
    np.testing.assert_array_equal(again.tree.leaves(np.arange(6)), [1, 1, 1, 0, 0, 0])
    again.add(0, 5.0, np.full(2, 6, np.float32), terminal=False)
    assert again.tree.leaves([3]).tolist() == [1.0] and len(again) == 4


def test_each_minibatch_of_a_burst_is_stratified_and_normalised_on_its_own():
    mem = filled(7)
    _, _, ticket = mem.sample_prioritized(7, beta=1.0)
    mem.update_priorities(ticket, np.array([0.0, 0.75, 3.75, 8.75, 0.75, 3.75, 8.75])[ticket[0]])
    _, weights, (idx, _) = mem.sample_prioritized(8, beta=1.0, minibatches=4)
    assert len({tuple(row) for row in idx.reshape(4, 2)}) > 1  # rows with other smallest p
    for k in range(4):
        row, slots = weights[2 * k:2 * (k + 1)], idx[2 * k:2 * (k + 1)]
        assert row.max() == 1.0
        p = mem.tree.leaves(slots)
        np.testing.assert_allclose(row, p.min() / p, rtol=1e-6)  # beta 1: w ~ 1 / P
        # one draw in each half of the mass: the cumulative mass before each draw rises
        assert np.all(np.diff(slots) >= 0)


def mlp_config(**changes):
    return preset("cartpole").replace(hidden_units=(8,), batch_size=4, seed=0, **changes)


def test_the_loss_is_the_mean_of_the_weighted_sample_losses():
    rng = np.random.default_rng(0)
    states = rng.normal(size=(4, 4)).astype(np.float32)
    batch = (states, np.array([0, 1, 0, 1]), rng.normal(size=4).astype(np.float32),
             rng.normal(size=(4, 4)).astype(np.float32), np.zeros(4, np.float32),
             np.full(4, 0.99, np.float32), np.zeros((4, 4), np.int32))
    weights = np.array([1.0, 0.5, 0.25, 0.0], np.float32)
    config = mlp_config(replay="prioritized", max_steps=100, loss="huber")
    prioritized = DeepQNetwork(2, input_dimension=(4,), config=config, input_dtype="float32")
    uniform = DeepQNetwork(2, input_dimension=(4,), config=mlp_config(loss="huber"),
                           input_dtype="float32")
    uniform.model.set_weights(prioritized.model.get_weights())
    uniform.update_target()
    (loss,), errors = prioritized.train_burst((*batch, weights))
    delta = np.abs(errors[0])
    huber = np.where(delta <= 1, 0.5 * delta ** 2, delta - 0.5)
    assert loss == pytest.approx(np.mean(weights * huber), rel=1e-5)
    # the TD errors are those of the batch the uniform net trains on, before the step
    (uniform_loss,), uniform_errors = uniform.train_burst(batch)
    np.testing.assert_allclose(errors, uniform_errors, rtol=1e-5)
    assert uniform_loss == pytest.approx(np.mean(huber), rel=1e-5)


def test_the_agent_anneals_beta_and_writes_the_td_errors_as_priorities():
    config = mlp_config(replay="prioritized", max_steps=1000, memory_size=64,
                        learner_thread=True, priority_beta=0.4)
    agent = Agent(2, input_dimension=(4,), config=config, frame_dtype=np.float32)
    assert agent.learner is not None  # the threaded path: errors come back on a join
    written = []
    update = agent.memory.update_priorities
    agent.memory.update_priorities = lambda ticket, errors: (
        written.append((ticket[0].copy(), np.asarray(errors))), update(ticket, errors))
    rng = np.random.default_rng(1)

    def store(count):
        for _ in range(count):
            agent.store_transition(rng.normal(size=4), int(rng.integers(2)), 1.0,
                                   rng.normal(size=4), False)
    store(20)
    agent.step_count = 500
    assert agent.priority_beta() == pytest.approx(0.7)
    agent.learn(3)
    store(2)  # the env steps on while the burst trains
    assert written == []  # not before the burst is joined
    agent.learn(3)  # the burst in flight is joined and its priorities written first
    assert len(written) == 1 and len(agent.tickets) == 1
    agent.wait()
    assert agent.tickets == [] and len(written) == 2
    idx, errors = written[1]
    assert idx.size == errors.size == 3 * config.batch_size
    last = {int(i): e for i, e in zip(idx, errors)}  # a slot drawn twice: its last error
    expected = (np.abs(list(last.values())) + config.priority_epsilon) ** config.priority_alpha
    np.testing.assert_allclose(agent.memory.tree.leaves(list(last)), expected, rtol=1e-6)
    agent.step_count = 5000
    assert agent.priority_beta() == 1.0


@pytest.mark.parametrize("changes, fragment", [
    ({"num_envs": 2}, "one env"),
    ({"max_steps": None}, "set one of them"),
])
def test_prioritized_replay_refusals(changes, fragment):
    with pytest.raises(UserError, match=fragment):
        mlp_config(**{"replay": "prioritized", "max_steps": 100, **changes}).validate()


RUN = ["--config", "cartpole", "--seed", "0", "--set", "tensorboard=0", "deterministic=1",
       "plot_every=0", "learn_start=100", "max_steps=600", "replay=prioritized",
       "final_eval_episodes=0", "eval_every=0"]


def test_a_stopped_and_resumed_prioritized_run_equals_the_uninterrupted_one(tmp_path):
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    # the uninterrupted run beside the first part: independent, and equal under op determinism
    with started([*RUN, "--run-dir", whole], tmp_path / "whole.err") as uninterrupted, \
            started([*RUN, "--run-dir", parts, "--steps", 300], tmp_path / "parts.err") as first:
        for run, name in ((uninterrupted, "whole"), (first, "parts")):
            assert run.wait(timeout=300) == 0, (tmp_path / f"{name}.err").read_text()[-2000:]
    resumed = run_main("--load", parts / "checkpoint.h5", "--json")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert json.loads(resumed.stdout.strip().splitlines()[-1])["steps"] == 600
    # the priorities and the largest one are in the replay file, and equal
    assert checkpoint.differences(whole / "checkpoint.h5", parts / "checkpoint.h5") == []
    with np.load(checkpoint.replay_path(whole / "checkpoint.h5")) as arrays:
        priorities = arrays["priorities"]
        assert arrays["priority_meta"][0] > 1.0  # TD errors have raised the largest
        assert len(np.unique(priorities[priorities > 0])) > 100  # not all at one value
