import numpy as np
import pytest

from keras_dqn.replay_memory import ReplayMemory


def frame(value):
    return np.full((2, 2), value, dtype=np.uint8)


def memory(capacity=16, history=3, seed=0):
    return ReplayMemory(capacity, (2, 2), np.uint8, history, np.random.default_rng(seed))


def play(mem, first, values, end="terminal"):
    """One episode: frames first, values...; the last step terminates or truncates."""
    mem.start_episode(frame(first))
    for i, value in enumerate(values):
        last = i == len(values) - 1
        mem.add(i % 3, float(value), frame(value), terminal=last and end == "terminal",
                episode_end=last)


def stack_values(mem, index):
    return mem.states(np.array([index]))[0, :, 0, 0].tolist()


def test_stack_repeats_the_first_frame_of_its_episode():
    mem = memory()
    play(mem, 1, [2, 3, 4])          # slots 0..3
    play(mem, 11, [12, 13])          # slots 4..6
    assert stack_values(mem, 0) == [1, 1, 1]
    assert stack_values(mem, 2) == [1, 2, 3]
    assert stack_values(mem, 3) == [2, 3, 4]
    assert stack_values(mem, 4) == [11, 11, 11]   # never reaches into the previous episode
    assert stack_values(mem, 5) == [11, 11, 12]


def test_sample_never_starts_at_an_episode_end_and_next_state_follows():
    mem = memory()
    play(mem, 1, [2, 3, 4])
    play(mem, 11, [12, 13])
    states, actions, rewards, next_states, terminals = mem.sample(200)
    assert len(mem) == 5
    assert np.all(states[:, -1, 0, 0] != 4) and np.all(states[:, -1, 0, 0] != 13)
    assert np.array_equal(next_states[:, :-1], states[:, 1:])  # the next stack shifts by one
    for s, r, n in zip(states[:, -1, 0, 0], rewards, next_states[:, -1, 0, 0]):
        assert n == r and n == s + 1            # reward stored = next frame value here


def test_terminal_versus_truncated():
    mem = memory()
    play(mem, 1, [2, 3], end="terminal")
    play(mem, 21, [22, 23], end="truncated")
    assert mem.terminals[:6].tolist() == [False, True, False, False, False, False]
    assert mem.valid[:6].tolist() == [True, True, False, True, True, False]
    # The truncated step (slot 4) bootstraps from its real next state, frame 23.
    assert stack_values(mem, 5) == [21, 22, 23]


def test_wrap_around_overwrites_oldest_and_skips_stacks_across_the_cursor():
    mem = memory(capacity=8, history=3)
    play(mem, 0, list(range(1, 11)), end="truncated")  # 11 frames into 8 slots
    assert mem.count == 8 and mem.cursor == 3
    assert mem.frames[:, 0, 0].tolist() == [8, 9, 10, 3, 4, 5, 6, 7]
    idx = mem.sample_indices(500)
    # slot 2 is the episode's last frame; slots 3, 4 would stack frames from both sides of the
    # cursor (e.g. [9, 10, 3]); none of them is ever sampled.
    assert not set(idx.tolist()) & {2, 3, 4}
    assert stack_values(mem, 5) == [3, 4, 5]
    assert stack_values(mem, 1) == [7, 8, 9]   # a stack that wraps the array's end


def test_newest_index_is_not_sampled_until_its_step_is_known():
    mem = memory()
    mem.start_episode(frame(1))
    with pytest.raises(ValueError):
        mem.sample(1)
    mem.add(0, 1.0, frame(2), terminal=False)
    assert set(mem.sample_indices(50).tolist()) == {0}


def test_bytes_per_transition_within_two_percent_of_one_frame():
    mem = ReplayMemory(1000, (84, 84), np.uint8, 4, np.random.default_rng(0))
    assert mem.nbytes / 1000 <= 1.02 * 84 * 84


def test_state_dict_round_trip():
    mem = memory()
    play(mem, 1, [2, 3, 4])
    other = memory(seed=1)
    other.load_state_dict(mem.state_dict())
    assert len(other) == len(mem) and other.cursor == mem.cursor
    assert np.array_equal(other.frames, mem.frames)
    with pytest.raises(ValueError):
        memory(capacity=8).load_state_dict(mem.state_dict())


def test_lanes_keep_interleaved_episodes_apart():
    """Two envs stepping in turn: each lane's stacks hold only its own episode's frames."""
    from keras_dqn.replay_memory import MultiLaneMemory
    mem = MultiLaneMemory(32, (2, 2), np.uint8, 3, np.random.default_rng(0), lanes=2)
    mem.lane(0).start_episode(frame(10))
    mem.lane(1).start_episode(frame(100))
    for step in range(1, 6):
        for lane, base in ((0, 10), (1, 100)):
            mem.lane(lane).add(lane, float(base), frame(base + step), terminal=False)
    assert len(mem) == 10
    states, actions, rewards, next_states, _ = mem.sample(64)
    for state, action, reward, following in zip(states, actions, rewards, next_states):
        base = 10 if action == 0 else 100
        assert reward == base
        values = state[:, 0, 0].astype(int)
        assert ((values >= base) & (values <= base + 5)).all()  # never the other lane's frames
        assert following[-1, 0, 0] == values[-1] + 1
    copy = MultiLaneMemory(32, (2, 2), np.uint8, 3, np.random.default_rng(1), lanes=2)
    copy.load_state_dict(mem.state_dict())
    assert len(copy) == 10 and copy.lane(1).frames.tolist() == mem.lane(1).frames.tolist()
    with pytest.raises(ValueError, match="lanes"):
        MultiLaneMemory(48, (2, 2), np.uint8, 3, np.random.default_rng(1), lanes=3) \
            .load_state_dict(mem.state_dict())


def test_a_replay_of_several_lanes_into_one_is_refused_by_name():
    """A 2-env run resumed with num_envs=1: its replay file holds lane0_*, lane1_*; the resume
    says so and starts with an empty memory (checkpoint.restore turns the ValueError into that
    line), where it once ended in KeyError 'meta is not a file in the archive'."""
    from keras_dqn.replay_memory import MultiLaneMemory
    lanes = MultiLaneMemory(32, (2, 2), np.uint8, 3, np.random.default_rng(0), 2)
    with pytest.raises(ValueError, match="saved replay has 2 lanes, this run 1"):
        memory(capacity=16).load_state_dict(lanes.state_dict())


def n_step_memory(capacity=16, history=1, n_step=3, gamma=0.5, kind=ReplayMemory):
    return kind(capacity, (1,), np.float32, history, np.random.default_rng(0), n_step, gamma)


def step(mem, reward, value, terminal=False, episode_end=None):
    mem.add(0, float(reward), np.array([float(value)], np.float32), terminal, episode_end)


def sampled(mem, draws=400):
    return set(mem.sample_indices(draws).tolist())


def batch_at(mem, slots):
    """(returns, discounts, terminals, bootstrap states' frames) of the transitions at slots."""
    states, actions, returns, next_states, terminals, discounts = mem.transitions_at(
        np.array(slots))
    return returns.tolist(), discounts.tolist(), terminals.tolist(), next_states[..., 0].tolist()


def test_the_newest_transitions_of_an_open_episode_wait_for_their_n_steps():
    """Dopamine's invalid_range: a transition whose n steps are not all written yet would
    return fewer rewards and bootstrap from the newest frame; it is never drawn until its
    window is complete (n steps after it, or its episode's end)."""
    mem = n_step_memory()
    mem.start_episode(np.array([0.0], np.float32))
    step(mem, 1, 1)
    step(mem, 2, 2)  # slots 0 and 1: 2 and 1 steps after them
    assert len(mem) == 0
    with pytest.raises(ValueError, match="can be sampled yet"):
        mem.sample(4)
    for value in (3, 4, 5):
        step(mem, value, value)  # slots 0..4 transitions, slot 5 the newest frame
    assert sampled(mem) == {0, 1, 2} and len(mem) == 3
    *_, discounts = mem.sample(64)
    assert set(discounts.tolist()) == {0.125}  # every draw sums 3 rewards
    step(mem, 6, 6)
    assert sampled(mem) == {0, 1, 2, 3}
    step(mem, 7, 7)
    assert sampled(mem) == {0, 1, 2, 3, 4}
    # a time limit cuts the game: its last n - 1 are complete at once, bootstrapping from
    # the last frame, 8, after their k < n steps
    step(mem, 8, 8, episode_end=True)
    assert sampled(mem) == set(range(8))
    assert batch_at(mem, [5, 6, 7]) == ([6 + 3.5 + 2, 7 + 4, 8], [0.125, 0.25, 0.5],
                                        [0.0] * 3, [8, 8, 8])


def test_n_step_returns_across_the_end_of_the_buffer():
    mem = n_step_memory(capacity=8, history=2)
    mem.start_episode(np.array([1.0], np.float32))
    step(mem, 1, 2)
    step(mem, 2, 3, terminal=True)  # episode A: slots 0, 1, its last frame 3 at slot 2
    mem.start_episode(np.array([10.0], np.float32))  # episode B from slot 3
    for k in range(1, 7):
        step(mem, 10 * k, 10 + k)  # frames 11..16 in slots 4..7, 0, 1
    assert mem.full and mem.cursor == 2
    # slots 7 and 0 have only 2 and 1 of their steps; slot 2 is A's last frame
    assert sampled(mem) == {3, 4, 5, 6}
    assert batch_at(mem, [3, 4, 5, 6]) == (
        [10 + 10 + 7.5, 20 + 15 + 10, 30 + 20 + 12.5, 40 + 25 + 15], [0.125] * 4, [0.0] * 4,
        [[12, 13], [13, 14], [14, 15], [15, 16]])
    assert mem.states(np.array([3]))[..., 0].tolist() == [[10, 10]]
    step(mem, 70, 17, terminal=True)  # slot 2 overwritten; B ends at slot 1
    assert sampled(mem) == {4, 5, 6, 7, 0, 1}
    assert batch_at(mem, [6, 7, 0, 1]) == (
        [40 + 25 + 15, 50 + 30 + 17.5, 60 + 35, 70], [0.125, 0.125, 0.25, 0.5],
        [0.0, 1.0, 1.0, 1.0], [[15, 16], [16, 17], [16, 17], [16, 17]])


def test_n_step_near_the_cursor_of_a_full_memory():
    """One long episode in 8 slots: the returns that end at the newest frame stop there, and
    none reads the oldest slots beyond it, which are the next to be overwritten."""
    mem = n_step_memory(capacity=8)
    mem.start_episode(np.array([0.0], np.float32))
    for value in range(1, 12):
        step(mem, value, value)  # frame k at slot k % 8, the step from it pays k + 1
    assert mem.full and mem.cursor == 4  # frames 4..11; 11, the newest, at slot 3
    assert sampled(mem) == {4, 5, 6, 7, 0}  # frames 9 and 10 (slots 1, 2) are not complete
    frames = [4, 5, 6, 7, 8]
    assert batch_at(mem, [4, 5, 6, 7, 0]) == (
        [k + 1 + (k + 2) / 2 + (k + 3) / 4 for k in frames], [0.125] * 5, [0.0] * 5,
        [k + 3 for k in frames])
    step(mem, 12, 12)  # frame 12 replaces frame 4 at slot 4
    assert sampled(mem) == {5, 6, 7, 0, 1}
    assert batch_at(mem, [1]) == ([10 + 5.5 + 3], [0.125], [0.0], [12])


def test_n_step_stops_at_a_lost_life_and_starts_afresh_after_it():
    """life_loss_terminal: training.py stores a lost life as terminal=True while the game
    goes on (episode_end=False): the return stops there without bootstrapping, and the next
    transition's window begins after it."""
    mem = n_step_memory()
    mem.start_episode(np.array([0.0], np.float32))
    step(mem, 1, 1)
    step(mem, 2, 2, terminal=True, episode_end=False)  # a life lost at slot 1
    assert mem.episode_open and sampled(mem) == {0, 1}  # their windows end at the terminal
    step(mem, 3, 3)
    again = n_step_memory()
    again.load_state_dict(mem.state_dict())  # a resumed run counts the waiting one again
    assert sampled(again) == sampled(mem) == {0, 1} and len(again) == len(mem) == 2
    for value in (4, 5, 6):
        step(mem, value, value)  # slots 2..5; slot 6 the newest frame
    assert sampled(mem) == {0, 1, 2, 3}
    assert batch_at(mem, [0, 1, 2, 3]) == (
        [1 + 1, 2, 3 + 2 + 1.25, 4 + 2.5 + 1.5], [0.25, 0.5, 0.125, 0.125],
        [1.0, 1.0, 0.0, 0.0], [2, 2, 5, 6])


def test_each_lane_holds_back_its_own_newest_transitions():
    from keras_dqn.replay_memory import MultiLaneMemory
    mem = MultiLaneMemory(32, (1,), np.float32, 1, np.random.default_rng(0), lanes=2,
                          n_step=3, gamma=0.5)
    for lane, steps in ((0, 5), (1, 2)):  # lane 1: only 2 steps, none with 3 after it
        mem.lane(lane).start_episode(np.array([0.0], np.float32))
        for value in range(1, steps + 1):
            step(mem.lane(lane), value, value)
    assert len(mem) == 3 and len(mem.lane(1)) == 0
    states, _, returns, next_states, _, discounts = mem.sample(64)
    assert set(discounts.tolist()) == {0.125}
    np.testing.assert_array_equal(returns, states[:, 0] + 1 + (states[:, 0] + 2) / 2
                                  + (states[:, 0] + 3) / 4)
    np.testing.assert_array_equal(next_states, states + 3)


def test_a_shorter_horizon_sums_fewer_rewards_as_a_memory_built_for_it_would():
    """anneal_steps samples a memory built for n_step with a smaller n and another gamma: the
    returns, discounts, terminals and bootstrap states of a memory built for that n and gamma."""
    long, short = n_step_memory(n_step=5, gamma=0.9), n_step_memory(n_step=2, gamma=0.5)
    for mem in (long, short):
        mem.start_episode(np.array([0.0], np.float32))
        for value in range(1, 10):
            step(mem, value, value, terminal=value == 6, episode_end=False)
    slots = [0, 1, 2, 3, 4, 5, 6]
    got = long.transitions_at(np.array(slots), (2, 0.5))
    for a, b in zip(got, short.transitions_at(np.array(slots))):
        np.testing.assert_array_equal(a, b)
    assert got[2].tolist() == [1 + 1, 2 + 1.5, 3 + 2, 4 + 2.5, 5 + 3, 6, 7 + 4]
    assert long.transitions_at(np.array([0]))[2].tolist() == pytest.approx(
        [sum(0.9 ** k * (k + 1) for k in range(5))])  # its own n and gamma when none is given


@pytest.mark.parametrize("kind", ["lanes", "prioritized"])
def test_the_lanes_and_prioritized_replay_sample_the_horizon_they_are_given(kind):
    """A long episode of reward 1: a horizon (2, 0.5) sums 1 + 0.5 with discount 0.25, where
    the memory's own (5, 0.9) would sum five rewards."""
    from keras_dqn.replay_memory import MultiLaneMemory, PrioritizedReplayMemory
    if kind == "lanes":
        mem = MultiLaneMemory(64, (1,), np.float32, 1, np.random.default_rng(0), 2, 5, 0.9)
        lanes = mem.lanes
    else:
        mem = n_step_memory(capacity=32, n_step=5, gamma=0.9, kind=PrioritizedReplayMemory)
        lanes = [mem]
    for lane in lanes:
        lane.start_episode(np.array([0.0], np.float32))
        for value in range(1, 20):
            step(lane, 1.0, value)
    parts = (mem.sample(16, (2, 0.5)) if kind == "lanes"
             else mem.sample_prioritized(16, 0.4, horizon=(2, 0.5))[0])
    assert set(parts[2].tolist()) == {1.5} and set(parts[5].tolist()) == {0.25}
    own = mem.sample(16) if kind == "lanes" else mem.sample_prioritized(16, 0.4)[0]
    np.testing.assert_allclose(own[5], 0.9 ** 5, rtol=1e-6)
