import gymnasium as gym
import numpy as np

from keras_dqn import environment
from keras_dqn.presets import preset
from keras_dqn.errors import UserError
from keras_dqn.preprocessing import preprocess, shift


def ms_pacman_frame():
    env, _ = environment.make_gym_env(preset("thesis"))
    observation, _ = env.reset(seed=0)
    env.close()
    return observation


def test_preprocess_real_ms_pacman_frame():
    observation = ms_pacman_frame()
    assert observation.shape == (210, 160)
    frame = preprocess(observation, 84, (0, 172))
    assert frame.shape == (84, 84) and frame.dtype == np.uint8
    # The score bar (rows 172+) is black and cropped: the bottom rows are the maze's wall.
    assert frame[-1].mean() > 20
    rgb = np.repeat(observation[..., None], 3, axis=2)
    assert preprocess(rgb, 84, (0, 172)).shape == (84, 84)


def test_shift_drops_oldest_and_appends_newest():
    stack = np.stack([np.full((2, 2), v, np.uint8) for v in (1, 2, 3, 4)])
    shifted = shift(stack, np.full((2, 2), 5, np.uint8))
    assert shifted[:, 0, 0].tolist() == [2, 3, 4, 5]


def test_pipeline_state_shapes():
    env, pipeline = environment.make_gym_env(preset("thesis"))
    observation, _ = env.reset(seed=0)
    state, frame = pipeline.reset(observation)
    assert state.shape == (4, 84, 84) and state.dtype == np.uint8
    assert all(np.array_equal(state[i], frame) for i in range(4))
    state, _ = pipeline.step(env.step(0)[0])
    assert state.shape == (4, 84, 84)
    env.close()


def test_thesis_id_is_an_alias_of_v5_without_sticky_actions():
    gym_id, kwargs, note = environment.resolve_env_id("MsPacmanDeterministic-v4")
    assert gym_id == "ALE/MsPacman-v5"
    assert kwargs == {"frameskip": 4, "repeat_action_probability": 0.0}
    assert "no longer registered" in note
    assert environment.resolve_env_id("BreakoutDeterministic-v4")[0] == "ALE/Breakout-v5"


def test_unknown_and_continuous_ids_are_user_errors():
    import pytest
    with pytest.raises(UserError, match="did you mean"):
        environment.resolve_env_id("CartPole-v9")
    with pytest.raises(UserError, match="car_racing"):
        environment.make_gym_env(preset("cartpole").replace(env_id="Pendulum-v1"))


def test_watchdog_truncates_a_frozen_episode():
    class Frozen(gym.ObservationWrapper):
        def observation(self, observation):
            return np.zeros(4, np.float32)
    env = environment.Watchdog(Frozen(gym.make("CartPole-v1")), limit=3)
    env.reset(seed=0)
    truncations = [env.step(0)[3] for _ in range(3)]
    assert truncations == [False, False, True]
