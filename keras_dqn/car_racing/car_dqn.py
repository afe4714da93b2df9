"""Report 003's `car_dqn`: what adapts the core DQN to CarRacing.

The discrete action tables of appendix B fed to the continuous env, the early stop on
consecutive negative rewards, the env (processimage, 3 stacked frames), exploration biased
to the gas and the reward increment. Env workers import this module: it stays light.
"""
from functools import partial

import gymnasium as gym
import numpy as np

from keras_dqn.environment import ActionRepeat
from keras_dqn.preprocessing import FramePipeline
from keras_dqn.plugin import clipped_reward

from keras_dqn.car_racing.processimage import processimage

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
    """exploration=gas: a gas action weighs `gas_weight`, any other action 1 (uniform: None)."""
    if config.exploration != "gas":
        return None
    table = action_table(config.car_actions)
    if len(table) != total_action:
        raise ValueError(f"exploration=gas expects {len(table)} actions, the env has {total_action}")
    weights = np.where(gas_actions(table), config.gas_weight, 1.0)
    return weights / weights.sum()


def learn_reward(config, reward, episode_steps):
    """The stored reward plus the report's increment, `reward_increment * steps into the
    episode`, on steps that earned a reward (or on all of them)."""
    value = clipped_reward(config, reward, episode_steps)
    if config.reward_increment and (config.reward_increment_on == "all" or reward > 0):
        value += config.reward_increment * episode_steps
    return value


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


def visited_tiles(car):
    return [tile.idx for tile in car.road if tile.road_visited]


def skipped_tiles(visited, margin=0, furthest=None):
    """Unvisited tiles at least `margin` behind the furthest visited one (tiles are numbered
    from the start along the way the car faces; `furthest` defaults to the highest visited)."""
    last = (max(visited, default=-1) if furthest is None else furthest) - margin
    return max(last + 1 - sum(1 for tile in visited if tile <= last), 0)


def advanced(furthest, visited, window):
    """The furthest tile reached, moved on only to visited tiles up to `window` ahead of it
    (half the lap): a car that spins back over the start line onto the lap's last tiles has
    not reached them."""
    ahead = [tile for tile in visited if 0 < tile - furthest <= window]
    return max(ahead, default=furthest)


class SkipPenalty(gym.Wrapper):
    """Marks `info["learn_penalty"] = penalty` on an agent step that leaves more tiles
    unvisited `margin` tiles behind the furthest one reached (a cut corner; the margin lets a
    wheel touch the next tiles out of order): at the test such a lap never completes and
    drives on to the frame cap, a cost far beyond the discount's horizon. The reward itself,
    so the score, is the env's; only the stored reward pays the penalty."""

    def __init__(self, env, penalty, margin=3):
        super().__init__(env)
        self.penalty, self.margin = penalty, margin
        self.furthest = self.skipped = 0

    def reset(self, **kwargs):
        result = self.env.reset(**kwargs)
        self.furthest = self.skipped = 0
        self.count(visited_tiles(self.env.unwrapped))
        return result

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        before = self.skipped
        if self.count(visited_tiles(self.env.unwrapped)) > before:
            info = {**info, "learn_penalty": self.penalty}
        return observation, reward, terminated, truncated, info

    def count(self, visited):
        self.furthest = advanced(self.furthest, visited, len(self.env.unwrapped.road) // 2)
        self.skipped = skipped_tiles(visited, self.margin, self.furthest)
        return self.skipped


class EarlyStop(gym.Wrapper):
    """Ends an episode after `limit` consecutive negative rewards (the car has left the road),
    ignoring the first `grace` steps. Marks `info["early_stop"]`; the end is a termination
    or, with terminal=False, a truncation."""

    def __init__(self, env, limit, grace=0, terminal=True):
        super().__init__(env)
        self.limit, self.grace, self.terminal = limit, grace, terminal
        self.negative = self.steps = 0

    def reset(self, **kwargs):
        self.negative = self.steps = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        self.negative = self.negative + 1 if reward < 0 and self.steps > self.grace else 0
        if self.negative >= self.limit and not (terminated or truncated):
            info = {**info, "early_stop": True}
            terminated, truncated = (True, False) if self.terminal else (False, True)
        return observation, reward, terminated, truncated, info

    def protocol_note(self):
        grace = f" after its first {self.grace} steps" if self.grace else ""
        return f"a game ended by {self.limit} negative rewards in a row{grace}"

    def get_state(self):
        return {"negative": self.negative, "steps": self.steps}, {}

    def set_state(self, values, arrays):
        self.negative, self.steps = int(values["negative"]), int(values["steps"])


def make_car_env(config, render_mode=None, for_eval=False):
    """CarRacing (continuous) behind the report's action table, with the action repeat and,
    in training (or when early_stop_in_eval), the early stop; in training, the skip penalty;
    and its frame pipeline."""
    env = gym.make(config.env_id, render_mode=render_mode, continuous=True,
                   disable_env_checker=True)  # it would warn about the skipped frames
    env = DiscreteActions(env, action_table(config.car_actions))
    if config.action_repeat > 1:
        env = CarActionRepeat(env, config.action_repeat)
    if config.max_negative_rewards and (config.early_stop_in_eval or not for_eval):
        env = EarlyStop(env, config.max_negative_rewards, config.early_stop_grace,
                        config.early_stop_terminal)
    if config.skip_penalty and not for_eval:
        env = SkipPenalty(env, config.skip_penalty)
    size = env.observation_space.shape[:2]
    return env, FramePipeline(partial(processimage, mask=config.mask), config.frame_stack, size,
                              np.uint8)
