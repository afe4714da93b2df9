"""The atari100k preset: its recipe, ALE's sticky actions, the test protocol it states, and a
short real run on an ALE game through main.py."""
import json

import pytest

from conftest import run_here
from keras_dqn.overrides import apply_overrides
from keras_dqn.presets import preset
from keras_dqn.environment import make_gym_env
from keras_dqn.errors import UserError
from keras_dqn.evaluation import protocol


def test_the_preset_is_the_drq_epsilon_recipe():
    config = preset("atari100k")
    recipe = dict(
        max_steps=100_000, double_dqn=True, dueling=True, n_step=10, train_every=1,
        gradient_steps=1, target_update_every=1, target_update_unit="training_steps",
        learn_start=1_600, epsilon=1.0, epsilon_min=0.01, epsilon_test=0.001, optimizer="adam",
        learning_rate=1e-4, optimizer_epsilon=1.5e-4, discount_factor=0.99, batch_size=32,
        network="thesis_cnn", hidden_units=(512,), frame_stack=4, frame_size=84,
        life_loss_terminal=True, repeat_action_probability=0.0, augment="shift",
        augment_pad=4, final_eval_episodes=100, crop_top=0, crop_bottom=210, frame_pool=4,
        conv_padding="same")
    assert {name: getattr(config, name) for name in recipe} == recipe
    assert config.epsilon - 5_000 * config.epsilon_decay == pytest.approx(0.01)  # over 5k steps
    assert config.validate() is config


def test_sticky_actions_reach_ale_and_are_refused_elsewhere():
    env, _ = make_gym_env(preset("atari100k").replace(env_id="ALE/Breakout-v5"))
    assert env.unwrapped.ale.getFloat("repeat_action_probability") == 0.0
    env.close()
    env, _ = make_gym_env(preset("atari100k").replace(env_id="ALE/Breakout-v5",
                                                     repeat_action_probability=None))
    assert env.unwrapped.ale.getFloat("repeat_action_probability") == pytest.approx(0.25)
    env.close()
    with pytest.raises(UserError, match="repeat_action_probability is for ALE games; CartPole"):
        make_gym_env(preset("cartpole").replace(repeat_action_probability=0.0))


@pytest.mark.parametrize("pool", [2, 4])
def test_a_pooled_frame_is_the_max_of_the_last_emulator_frames(pool):
    """MaxPoolFrames against ALE stepped one frame at a time with the same actions: each agent
    frame is the pixelwise max of the last `pool` of its 4 frames, the rewards are summed."""
    import gymnasium as gym
    import numpy as np
    config = preset("atari100k").replace(frame_pool=pool, watchdog_steps=0)
    pooled, _ = make_gym_env(config)
    single = gym.make("ALE/MsPacman-v5", frameskip=1, repeat_action_probability=0.0,
                      obs_type="grayscale")
    first, _ = pooled.reset(seed=3)
    np.testing.assert_array_equal(first, single.reset(seed=3)[0])
    rng, changed, ended = np.random.default_rng(0), 0, False
    while not ended:  # a whole game: its last step may end inside the frameskip
        action = int(rng.integers(0, 9))
        observation, reward, terminated, truncated, _ = pooled.step(action)
        frames, total = [], 0.0
        for _ in range(4):
            frame, part, single_over, single_cut, _ = single.step(action)
            frames.append(frame)
            total += part
            if single_over or single_cut:
                break
        ended = terminated or truncated
        assert ended == (single_over or single_cut)
        window = frames[4 - pool:]  # the frames MaxPoolFrames pools
        np.testing.assert_array_equal(observation, np.maximum.reduce(window or frames[-1:]))
        assert reward == total
        changed += not np.array_equal(observation, frames[-1])
    assert changed > 10  # the pool shows what the last frame alone does not
    pooled.close()
    single.close()


def test_frame_pool_beyond_the_frameskip_or_off_ale_is_refused():
    with pytest.raises(UserError, match="frame_pool=5: ALE/MsPacman-v5 skips 4 frames"):
        make_gym_env(preset("atari100k").replace(frame_pool=5))
    with pytest.raises(UserError, match="frame_pool is for ALE games; CartPole-v1"):
        make_gym_env(preset("cartpole").replace(frame_pool=2))
    from keras_dqn.car_racing.settings import PRESET as CAR
    for setting in ("frame_pool=2", "repeat_action_probability=0"):
        with pytest.raises(UserError, match=f"{setting.split('=')[0]} is for ALE games, not Car"):
            apply_overrides(CAR, [setting])


def test_the_protocol_says_what_a_test_plays():
    config = preset("atari100k")
    env, _ = make_gym_env(config, for_eval=True)
    assert protocol(config, env, 100) == (
        "100 episodes, epsilon 0.001, whole games (every life), scores unclipped, a game capped "
        "at 27,000 agent steps (108,000 frames), sticky actions 0, a game ended after 1,000 "
        "steps of an unchanged screen")
    env.close()
    repeated = config.replace(action_repeat=2, watchdog_steps=0)  # 2 x 4 frames a step
    env, _ = make_gym_env(repeated, for_eval=True)
    assert "a game capped at 13,500 agent steps (108,000 frames), sticky actions 0" == \
        protocol(repeated, env, 100).split("unclipped, ")[1]
    env.close()
    env, _ = make_gym_env(preset("cartpole"))
    assert protocol(preset("cartpole"), env, 10) == (
        "10 episodes, epsilon 0, scores unclipped, a game capped at 500 env steps")
    env.close()


def test_the_preset_trains_on_another_game_and_its_tests_state_their_protocol(tmp_path):
    """`--env ALE/Breakout-v5 --config atari100k`, shortened: the final test and --evaluate
    print the protocol they ran and put it in their JSON."""
    run_dir = tmp_path / "breakout"
    small = ["memory_size=3000", "learn_start=200", "max_steps=400", "final_eval_episodes=1",
             "batch_size=8", "tensorboard=0", "watchdog_steps=200"]
    result = run_here("--env", "ALE/Breakout-v5", "--config", "atari100k", "--seed", "1",
                      "--run-dir", run_dir, "--json", "--set", *small, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "final test protocol: 1 episode, epsilon 0.001, whole games" in result.stdout
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 400 and summary["training_count"] > 150
    assert summary["final_eval"]["protocol"].startswith("1 episode, epsilon 0.001")
    tested = run_here("--load", run_dir / "checkpoint.h5", "--evaluate", "1", "--json")
    assert tested.returncode == 0, tested.stderr[-2000:]
    assert "\nprotocol: 1 episode, epsilon 0.001" in tested.stdout
    assert "sticky actions 0" in json.loads(tested.stdout.strip().splitlines()[-1])["protocol"]


def test_each_part_of_the_protocol_is_read_from_the_env():
    """Where a part is false for the env built, the line says what is true instead: a wrapper
    that ends a game at a lost life, one that changes the scores, one that ends games early."""
    import ale_py
    import gymnasium as gym

    from keras_dqn.car_racing.car_dqn import EarlyStop
    gym.register_envs(ale_py)
    config = preset("atari100k")
    class LifeLossEnds(gym.Wrapper):  # as gymnasium's AtariPreprocessing names it
        terminal_on_life_loss = True
    env = LifeLossEnds(gym.make("ALE/Pong-v5"))
    clipped = gym.wrappers.ClipReward(env, -1, 1)
    assert protocol(config, clipped, 5).startswith(
        "5 episodes, epsilon 0.001, a game ends at each lost life, scores as ClipReward changes "
        "them, a game capped at 27,000 agent steps (108,000 frames), sticky actions 0.25")
    env.close()
    cartpole = EarlyStop(gym.make("CartPole-v1"), 8, grace=50)
    assert protocol(preset("cartpole"), cartpole, 1) == (
        "1 episode, epsilon 0, scores unclipped, a game capped at 500 env steps, a game ended "
        "by 8 negative rewards in a row after its first 50 steps")
    cartpole.close()
