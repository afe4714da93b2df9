"""Report 003's `car_dqn`: what adapts the core DQN to CarRacing.

The discrete action tables of appendix B fed to the continuous env, the env adapter (processimage,
3 stacked frames), exploration biased to the gas, and the `car_racing` preset (appendix D).
"""
import gymnasium as gym
import numpy as np

from config import Config
from environment import ActionRepeat
from errors import UserError
from preprocessing import FramePipeline

from car_racing.processimage import processimage

CAR_FRAME = 96  # CarRacing's state_pixels

# (steering, gas, brake); steering -1 is left. Appendix B, in the report's order.
ALL_ACTIONS = np.array([[s, g, b] for s in (-1, 0, 1) for g in (1, 0) for b in (0.5, 0)],
                       dtype=np.float32)
SELECTED_ACTIONS = np.array([[-1, 0, 0], [0, 1, 0], [0, 0, 0.5], [0, 0, 0], [1, 0, 0]],
                            dtype=np.float32)


def action_table(count):
    return {5: SELECTED_ACTIONS, 12: ALL_ACTIONS}[count]


def gas_actions(table):
    """Actions that accelerate without braking (the ones the report's exploration favours)."""
    return (table[:, 1] > 0) & (table[:, 2] == 0)


def gas_weights(config, total_action):
    """exploration=gas: a gas action weighs `gas_weight`, any other action 1."""
    table = action_table(config.car_actions)
    if len(table) != total_action:
        raise ValueError(f"exploration=gas expects {len(table)} actions, the env has {total_action}")
    weights = np.where(gas_actions(table), config.gas_weight, 1.0)
    return weights / weights.sum()


class DiscreteActions(gym.ActionWrapper):
    """Action i of the table is sent to the continuous CarRacing env as its (steer, gas, brake)."""

    def __init__(self, env, table):
        super().__init__(env)
        self.table = table
        self.action_space = gym.spaces.Discrete(len(table))

    def action(self, action):
        return self.table[int(action)]


class CarActionRepeat(ActionRepeat):
    """The core's action repeat, drawing only the frame the agent sees: CarRacing renders every
    frame at 1000x800 and scales it to 96x96, most of its cost, and the in-between frames of a
    repeated action are never looked at. Physics and rewards still run on every frame."""

    def frame(self, action, last):
        car = self.env.unwrapped
        if last:
            return self.env.step(action)
        car._render = _no_render  # an instance attribute shadows the method for one step
        try:
            return self.env.step(action)
        finally:
            del car._render

    def observe(self):
        return self.env.unwrapped._render("state_pixels")


def _no_render(mode):
    return None


def make_car_env(config, render_mode=None, for_eval=False):
    """CarRacing-v3 (continuous) behind the report's action table, and its frame pipeline."""
    if config.env_id not in gym.registry or not config.env_id.startswith("CarRacing"):
        raise UserError(f"env_adapter=car_racing drives CarRacing (e.g. CarRacing-v3), "
                        f"not {config.env_id!r}")
    if config.frame_size != CAR_FRAME:
        raise UserError(f"frame_size={config.frame_size}: CarRacing's frames are "
                        f"{CAR_FRAME}x{CAR_FRAME} and are fed as they are; leave frame_size at "
                        f"{CAR_FRAME}")
    env = gym.make(config.env_id, render_mode=render_mode, continuous=True,
                   disable_env_checker=True)  # it would warn about the skipped frames
    env = DiscreteActions(env, action_table(config.car_actions))
    if config.action_repeat > 1:
        env = CarActionRepeat(env, config.action_repeat)
    size = env.observation_space.shape[:2]
    return env, FramePipeline(processimage, config.frame_stack, size, np.uint8)


PRESET = Config(
    env_id="CarRacing-v3", env_adapter="car_racing", network="car_cnn", hidden_units=(400,),
    l2_regularization=1e-6, optimizer="adam", learning_rate=0.001, lr_decay_rate=0.7,
    lr_decay_steps=200_000, loss="mse",
    epsilon=1.0, epsilon_min=0.05, epsilon_decay=0.95 / 100_000, epsilon_test=0.0,
    learn_start=1_000, memory_size=150_000, target_update_every=1_000, batch_size=64,
    discount_factor=0.95, train_every=1, frame_stack=3, frame_size=CAR_FRAME, clip_rewards=False,
    watchdog_steps=0, action_repeat=3, max_negative_rewards=8, early_stop_grace=10,
    reward_increment=0.2, reward_increment_on="positive", exploration="gas", car_actions=5,
    gas_weight=15.0, num_envs=2, eval_every=25_000, eval_episodes=5, eval_frames=0,
    plot_every=50, checkpoint_every=25_000, best_by="avg100", max_episodes=100_000,
)
