"""Making Gymnasium environments: id checks, the thesis's old Atari ids, the watchdog, the
action repeat.

Imports Gymnasium and ALE only, never TensorFlow, so bad ids fail fast.
"""
import difflib
import functools
import re

import gymnasium as gym
import numpy as np

from keras_dqn.errors import UserError
from keras_dqn.preprocessing import GAME_CROPS, FramePipeline, preprocess, vector_frame

_DETERMINISTIC_V4 = re.compile(r"^(?P<game>[A-Za-z]+)Deterministic-v4$")


def _register_ale():
    try:
        import ale_py
    except ImportError:  # Atari ids then simply stay unknown
        return
    ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)  # no banner on every start
    gym.register_envs(ale_py)


def resolve_env_id(env_id):
    """(gymnasium id, make kwargs, note for the log). `XDeterministic-v4`, gone from ale-py
    0.12, meant frameskip 4 without sticky actions: it maps to `ALE/X-v5` with exactly that."""
    if not env_id:
        raise UserError("no environment id given: pass --env, for example --env ALE/MsPacman-v5")
    _register_ale()
    match = _DETERMINISTIC_V4.match(env_id)
    if match and env_id not in gym.registry:
        target = f"ALE/{match['game']}-v5"
        if target in gym.registry:
            kwargs = {"frameskip": 4, "repeat_action_probability": 0.0}
            return target, kwargs, (f"{env_id} is no longer registered; using {target} with "
                                    f"frameskip=4, repeat_action_probability=0 (what it meant)")
    if env_id not in gym.registry:
        close = difflib.get_close_matches(env_id, list(gym.registry), n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(close)}?" if close else "; see gymnasium.pprint_registry()"
        raise UserError(f"unknown environment id {env_id!r}{hint}")
    return env_id, {}, None


def is_atari(gym_id):
    return gym.registry[gym_id].entry_point == "ale_py.env:AtariEnv"


class Watchdog(gym.Wrapper):
    """Truncates an episode whose observation has not changed for `limit` steps (the thesis's
    activity diagram restarts such an episode)."""

    def __init__(self, env, limit):
        super().__init__(env)
        self.limit = limit
        self.unchanged = 0
        self.last = None

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        self.unchanged, self.last = 0, observation
        return observation, info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.unchanged = self.unchanged + 1 if np.array_equal(observation, self.last) else 0
        self.last = observation
        if self.unchanged >= self.limit and not terminated:
            truncated = True
            info = {**info, "watchdog": True}
        return observation, reward, terminated, truncated, info

    def protocol_note(self):
        return f"a game ended after {self.limit:,} steps of an unchanged screen"

    def get_state(self):
        return {"unchanged": self.unchanged}, {"last": np.asarray(self.last)}

    def set_state(self, values, arrays):
        self.unchanged, self.last = int(values["unchanged"]), arrays["last"]


class ActionRepeat(gym.Wrapper):
    """One agent step = `repeat` env frames with the same action; the rewards are summed."""

    def __init__(self, env, repeat):
        super().__init__(env)
        self.repeat = repeat

    def step(self, action):
        total = 0.0
        for k in range(self.repeat):
            observation, reward, terminated, truncated, info = self.frame(action, k == self.repeat - 1)
            total += float(reward)
            if terminated or truncated:
                break
        if observation is None:
            observation = self.observe()
        return observation, total, terminated, truncated, info

    def frame(self, action, last):
        """One env frame; a subclass may skip drawing frames the agent never sees (not last),
        returning None as their observation."""
        return self.env.step(action)

    def observe(self):
        raise NotImplementedError("frame() skipped the observation of an episode's last frame")


class MaxPoolFrames(gym.Wrapper):
    """ALE's frameskip done here instead of in ALE (whose env then skips nothing), so that the
    agent's frame can be the pixelwise max of the last `pool` emulator frames: sprites a game
    draws on alternate frames (Ms. Pac-Man draws one ghost a frame) are all seen."""

    def __init__(self, env, skip, pool):
        super().__init__(env)
        self.skip, self.pool = skip, pool

    def step(self, action):
        total, recent = 0.0, []
        for k in range(self.skip):
            observation, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if k >= self.skip - self.pool:
                recent.append(observation)
            if terminated or truncated:
                break
        pooled = np.maximum.reduce(recent) if len(recent) > 1 else observation
        return pooled, total, terminated, truncated, info


def find_wrapper(env, kind):
    """The first wrapper of `kind` around the env, or None."""
    while env is not None and not isinstance(env, kind):
        env = getattr(env, "env", None)
    return env


def frames_per_step(env):
    """Emulator frames in one agent step: ALE's frameskip times the skips of our wrappers;
    None where ALE draws its frameskip at random (the v0/v4 ids)."""
    frames, layer = 1, env
    while True:
        frames *= getattr(layer, "skip", 1) * getattr(layer, "repeat", 1)
        if not hasattr(layer, "env"):
            skip = getattr(layer, "_frameskip", 1)
            return frames * skip if isinstance(skip, int) else None  # a random frameskip
        layer = layer.env


def _pooled_frameskip(config, gym_id, kwargs):
    """frame_pool > 1: the frameskip our MaxPoolFrames does (the id's own, or the alias's),
    or a one-line error where it cannot."""
    skip = kwargs.get("frameskip", gym.spec(gym_id).kwargs.get("frameskip", 1))
    if not isinstance(skip, int) or config.frame_pool > skip:
        raise UserError(f"frame_pool={config.frame_pool}: {config.env_id} skips {skip} frames "
                        f"a step; frame_pool pools within a whole frameskip: set it to at "
                        f"most that")
    return skip


def make_gym_env(config, render_mode=None, for_eval=False):
    """The core's env: any registered Gymnasium env with discrete actions (ALE screens or
    vectors) with `action_repeat` and the watchdog, and the pipeline of its frames."""
    gym_id, kwargs, _ = resolve_env_id(config.env_id)
    atari = is_atari(gym_id)
    if atari:
        kwargs = {**kwargs, "obs_type": "grayscale"}  # ALE's own grey: no RGB conversion per step
        if config.repeat_action_probability is not None:
            kwargs["repeat_action_probability"] = config.repeat_action_probability
        skip = _pooled_frameskip(config, gym_id, kwargs) if config.frame_pool > 1 else None
        if skip is not None:
            kwargs["frameskip"] = 1
    else:
        for name, unset in (("repeat_action_probability", None), ("frame_pool", 1)):
            if getattr(config, name) != unset:
                raise UserError(f"{name} is for ALE games; {config.env_id} is not one: set "
                                f"{name}={'none' if unset is None else unset}")
    env = gym.make(gym_id, render_mode=render_mode, **kwargs)
    if atari and skip is not None:
        env = MaxPoolFrames(env, skip, config.frame_pool)
    if not isinstance(env.action_space, gym.spaces.Discrete):
        env.close()
        raise UserError(f"{config.env_id} has a {type(env.action_space).__name__} action space; DQN "
                        f"needs discrete actions (for CarRacing use the car_racing configuration)")
    if config.action_repeat > 1:
        env = ActionRepeat(env, config.action_repeat)
    if config.watchdog_steps:
        env = Watchdog(env, config.watchdog_steps)
    try:
        return env, make_pipeline(config, env, atari)
    except UserError:
        env.close()
        raise


def make_pipeline(config, env, atari):
    space = env.observation_space
    shape = space.shape if isinstance(space, gym.spaces.Box) else None
    if atari:
        top, bottom = GAME_CROPS.get(env.unwrapped.spec.kwargs.get("game"), (0, None))
        top = top if config.crop_top is None else config.crop_top
        bottom = bottom if config.crop_bottom is None else config.crop_bottom
        frame_fn = functools.partial(preprocess, size=config.frame_size, crop=(top, bottom))
        return FramePipeline(frame_fn, config.frame_stack, (config.frame_size,) * 2, np.uint8)
    if shape is None or len(shape) != 1:
        what = f"shape {shape}" if shape is not None else f"a {type(space).__name__} space"
        raise UserError(f"{config.env_id}: observations of {what} are neither an ALE screen "
                        f"nor a vector; this tool handles those two")
    if config.network != "mlp":
        raise UserError(f"{config.env_id} gives vector observations: use --set network=mlp "
                        f"(or --config cartpole)")
    return FramePipeline(vector_frame, config.frame_stack, shape, np.float32)


def describe(config):
    """The log line about an aliased id, or None."""
    return resolve_env_id(config.env_id)[2]
