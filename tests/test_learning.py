"""Learning tests: a broken target, loss, replay or schedule leaves the agent near a random
policy's score.

CartPole (the MLP path; random play scores about 22): with op determinism the run is the same every time on one machine
and TensorFlow build: the cartpole preset with seed 0 reaches 151.5 ± 5.4 in its own final
test of 10 episodes after 15,000 steps here, so 100 leaves a margin for other CPUs. The final
test is the run's own, so the test pays one fresh process, not two.

Catch from pixels (the atari100k preset's path): the thesis CNN on stacked uint8 frames, with
that preset's Dueling and Double DQN, n-step returns, the random shift and the learner thread.
"""
import json

import gymnasium as gym
import numpy as np

from tests.conftest import run_main, training_parts


def test_cartpole_learns_with_a_fixed_seed(tmp_path):
    trained = run_main("--config", "cartpole", "--steps", "15000", "--seed", "0",
                       "--run-dir", tmp_path, "--set", "tensorboard=0", "deterministic=1",
                       "final_eval_episodes=10", "--json", timeout=600)
    assert trained.returncode == 0, trained.stderr[-2000:]
    result = json.loads(trained.stdout.strip().splitlines()[-1])["final_eval"]
    assert result["complete"] and result["episodes"] == 10 and result["mean"] >= 100, result


class PixelCatch(gym.Env):
    """Catch (as in bsuite) drawn as a grey screen: a ball falls one row a step down a
    ROWS x COLS grid; the paddle on the bottom row stays or moves a column left or right, and
    the game ends when the ball reaches the bottom row: +1 if the paddle is under it, else -1.
    Ball and paddle start in random columns, so the paddle often needs most of the game's
    ROWS - 1 steps to get there: the first moves count, and their values are bootstrapped
    (n_step below ROWS - 1), not only the last steps' returns."""
    ROWS, COLS, CELL = 6, 6, 6
    metadata = {"render_modes": []}

    def __init__(self, render_mode=None):
        self.observation_space = gym.spaces.Box(0, 255, (self.ROWS * self.CELL,
                                                         self.COLS * self.CELL), np.uint8)
        self.action_space = gym.spaces.Discrete(3)  # stay, left, right

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.ball_row = 0
        self.ball_col, self.paddle = (int(c) for c in self.np_random.integers(self.COLS, size=2))
        return self._screen(), {}

    def step(self, action):
        self.paddle = int(np.clip(self.paddle + (0, -1, 1)[int(action)], 0, self.COLS - 1))
        self.ball_row += 1
        ended = self.ball_row == self.ROWS - 1
        reward = (1.0 if self.paddle == self.ball_col else -1.0) if ended else 0.0
        return self._screen(), reward, ended, False, {}

    def _screen(self):
        grid = np.zeros((self.ROWS, self.COLS), np.uint8)
        grid[self.ball_row, self.ball_col] = 255
        grid[self.ROWS - 1, self.paddle] = 160
        return np.kron(grid, np.ones((self.CELL, self.CELL), np.uint8))


CATCH_ID = "PixelCatch-v0"
if CATCH_ID not in gym.registry:
    gym.register(CATCH_ID, entry_point=PixelCatch)


def make_catch(config, render_mode=None, for_eval=False):
    """The env and the pipeline of a screen env (a report's `make_env`): each screen through
    the core's Atari preprocessing (grey, resized to frame_size), frame_stack of them stacked.
    The core's own make_gym_env takes only ALE screens and vectors."""
    import functools

    from keras_dqn.preprocessing import FramePipeline, preprocess
    return gym.make(config.env_id), FramePipeline(
        functools.partial(preprocess, size=config.frame_size), config.frame_stack,
        (config.frame_size,) * 2, np.uint8)


def catch_config(seed=0):
    """The atari100k preset, its algorithm as it is (Dueling and Double DQN, Adam, Huber,
    augment=shift, a gradient step and a target sync every env step, the learner thread), on
    Catch, sized for CI: the smallest frames the thesis CNN takes, 'valid' padding (its
    'same' costs 3.5 times the multiply-adds, 27 ms a step here instead of 9), 2-step returns
    (its 10 would span whole 5-step games, never bootstrapped; with 2, the first three moves'
    values come through the target), a 2.5 times faster Adam, and a schedule for 3,000 steps."""
    from keras_dqn.presets import preset
    return preset("atari100k").replace(
        env_id=CATCH_ID, crop_top=None, crop_bottom=None, frame_pool=1,
        repeat_action_probability=None, frame_size=36, conv_padding="valid", n_step=2,
        learning_rate=2.5e-4, memory_size=5_000, learn_start=500, epsilon_decay=0.99 / 1_500,
        max_steps=3_000, precision="float32", tensorboard=False, save_replay=False,
        seed=seed).validate()


def catch_scores(agent, config, episodes=100):
    """(mean score of `agent`'s test play (epsilon_test), mean score of uniformly random
    play, the mean of the greedy action's Q-value on each test game's first screen)."""
    from keras_dqn.evaluation import evaluate
    env, pipeline = make_catch(config, for_eval=True)
    played = evaluate(agent, env, pipeline, episodes, seed=config.seed + 10_000)
    env.reset(seed=config.seed + 10_000)
    starts = []
    for _ in range(episodes):
        state, _ = pipeline.reset(env.reset()[0])
        starts.append(float(agent.networks.predict(state).max()))
    env.action_space.seed(config.seed)
    randomly = []
    while len(randomly) < episodes:
        _, reward, ended, _, _ = env.step(env.action_space.sample())
        if ended:
            randomly.append(reward)
            env.reset()
    env.close()
    return played["mean"], float(np.mean(randomly)), float(np.mean(starts))


def test_catch_from_pixels_learns_with_the_atari100k_algorithm(tmp_path):
    """3,000 steps: the test play catches (nearly) every ball, and the first screen's value
    is about the return of a catch, discount ** 4 = 0.96 (under 0.96 while the policy still
    misses some). The learner thread makes the run differ a little from one time to the next:
    seeds 0-3 scored 0.88-1.00 (random play: -0.56 to -0.74) with first-screen values
    0.63-0.79. Broken, seed 0 scored: the TD target's sign flipped -0.02; the n-step
    discount zeroed 0.72 once and -0.20 once, its first-screen value 0.03 (the first moves
    are learned from later rows' screens, not from their returns); the shift handing each
    sample the next sample's frames -0.56; the thread's join not telling the actor (it acts
    on the first weights it copied) -0.50."""
    from keras_dqn import training
    from keras_dqn.plugin import CORE, Plugin
    config = catch_config()
    plugin = Plugin("core", CORE.config_class, {}, make_catch)
    agent, envs, run = training_parts(config, tmp_path / "run", plugin)
    networks = agent.networks
    assert agent.learner is not None  # the thread trains (a CPU run acts in NumPy)
    assert networks.config.dueling and networks.config.double_dqn
    assert any(layer.name.startswith("conv2d") for layer in networks.model.layers)
    summary = training.train(agent, envs, config, run, steps=config.max_steps, callbacks=[])
    envs.close()
    assert int(networks.optimizer.iterations) == summary["training_count"] >= \
        config.max_steps - config.learn_start
    trained, random, start = catch_scores(agent, config)
    assert random < -0.3 and trained >= 0.7 and 0.4 <= start <= 1.2, (trained, random, start)
