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
