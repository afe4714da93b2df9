"""Making Gymnasium environments: id checks, the thesis's old Atari ids, the watchdog.

Imports Gymnasium and ALE only, never TensorFlow, so bad ids fail fast.
"""
import difflib
import functools
import re

import gymnasium as gym
import numpy as np

import hooks
from errors import UserError
from preprocessing import GAME_CROPS, FramePipeline, preprocess, vector_frame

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


class EarlyStop(gym.Wrapper):
    """Ends an episode after `limit` consecutive negative rewards (report 003: the car has left
    the road), ignoring the first `grace` steps. Marks `info["early_stop"]`; the end is a
    termination or, with terminal=False, a truncation."""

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

    def get_state(self):
        return {"negative": self.negative, "steps": self.steps}, {}

    def set_state(self, values, arrays):
        self.negative, self.steps = int(values["negative"]), int(values["steps"])


def _layers(env):
    layers = [env]
    while isinstance(layers[-1], gym.Wrapper):
        layers.append(layers[-1].env)
    return layers


def _base_kind(base):
    module = type(base).__module__
    if module.startswith("ale_py"):
        return "ale"
    if module.startswith("gymnasium.envs.classic_control") and hasattr(base, "state"):
        return "classic"
    return None


def snapshot(env):
    """The env's state between two steps, wrappers included, as (plain values, arrays), or
    None where it cannot be captured (a Box2D world): a resumed run then starts a new episode.
    ALE saves its emulator with its RNG; classic control its `state` vector; both their
    `np_random`; Gymnasium's TimeLimit its step count; our wrappers their counters."""
    layers = _layers(env)
    base = layers[-1]
    kind = _base_kind(base)
    if kind is None:
        return None
    values = {"layers": [type(layer).__name__ for layer in layers], "kind": kind,
              "np_random": base.np_random.bit_generator.state}
    arrays = {}
    for depth, layer in enumerate(layers[:-1]):
        if isinstance(layer, gym.wrappers.TimeLimit):
            values[f"{depth}.elapsed"] = layer._elapsed_steps
        if hasattr(layer, "get_state"):
            own_values, own_arrays = layer.get_state()
            values.update({f"{depth}.{k}": v for k, v in own_values.items()})
            arrays.update({f"{depth}.{k}": v for k, v in own_arrays.items()})
    if kind == "ale":
        state = base.ale.cloneState(include_rng=True).serialize()
        arrays["ale"] = np.frombuffer(state, dtype=np.uint8)
    else:
        arrays["state"] = np.asarray(base.state)
        values["steps_beyond_terminated"] = getattr(base, "steps_beyond_terminated", None)
    return values, arrays


def restore_snapshot(env, values, arrays):
    """Put `snapshot`'s state back into an env built by the same settings (reset once);
    False, changing nothing, when the env's layers differ from the snapshot's."""
    layers = _layers(env)
    base = layers[-1]
    if [type(layer).__name__ for layer in layers] != values["layers"] or \
            _base_kind(base) != values["kind"]:
        return False
    for depth, layer in enumerate(layers[:-1]):
        if isinstance(layer, gym.wrappers.TimeLimit):
            layer._elapsed_steps = int(values[f"{depth}.elapsed"])
        if hasattr(layer, "set_state"):
            prefix = f"{depth}."
            layer.set_state({k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)},
                            {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)})
    base.np_random.bit_generator.state = values["np_random"]
    if values["kind"] == "ale":
        import ale_py
        base.ale.restoreState(ale_py.ALEState(arrays["ale"].tobytes()))
    else:
        base.state = np.array(arrays["state"])
        if "steps_beyond_terminated" in values and hasattr(base, "steps_beyond_terminated"):
            base.steps_beyond_terminated = values["steps_beyond_terminated"]
    return True


def make_env(config, render_mode=None, for_eval=False):
    """The environment and the pipeline that turns its observations into states, built by the
    config's env adapter (which applies `action_repeat`), with the core's early stop around it."""
    if config.env_adapter not in hooks.ENV_ADAPTERS:
        raise UserError(f"env_adapter={config.env_adapter}: not available (import its package)")
    env, pipeline = hooks.ENV_ADAPTERS[config.env_adapter](config, render_mode, for_eval)
    if config.max_negative_rewards and (config.early_stop_in_eval or not for_eval):
        env = EarlyStop(env, config.max_negative_rewards, config.early_stop_grace,
                        config.early_stop_terminal)
    return env, pipeline


def make_gym_env(config, render_mode=None, for_eval=False):
    """Any registered Gymnasium env with discrete actions: ALE screens or vectors."""
    gym_id, kwargs, _ = resolve_env_id(config.env_id)
    atari = is_atari(gym_id)
    if atari:
        kwargs = {**kwargs, "obs_type": "grayscale"}  # ALE's own grey: no RGB conversion per step
    env = gym.make(gym_id, render_mode=render_mode, **kwargs)
    if not isinstance(env.action_space, gym.spaces.Discrete):
        env.close()
        raise UserError(f"{config.env_id} has a {type(env.action_space).__name__} action space; DQN "
                        f"needs discrete actions (for CarRacing use the car_racing configuration)")
    if config.action_repeat > 1:
        env = ActionRepeat(env, config.action_repeat)
    if config.watchdog_steps:
        env = Watchdog(env, config.watchdog_steps)
    return env, make_pipeline(config, env, atari)


hooks.ENV_ADAPTERS["gym"] = make_gym_env


def make_pipeline(config, env, atari):
    shape = env.observation_space.shape
    if atari:
        top, bottom = GAME_CROPS.get(env.unwrapped.spec.kwargs.get("game"), (0, None))
        top = top if config.crop_top < 0 else config.crop_top
        bottom = bottom if config.crop_bottom < 0 else config.crop_bottom
        frame_fn = functools.partial(preprocess, size=config.frame_size, crop=(top, bottom))
        return FramePipeline(frame_fn, config.frame_stack, (config.frame_size,) * 2, np.uint8)
    if len(shape) != 1:
        raise UserError(f"{config.env_id}: observations of shape {shape} are neither an ALE screen "
                        f"nor a vector; this tool handles those two")
    if config.network != "mlp":
        raise UserError(f"{config.env_id} gives vector observations: use --set network=mlp "
                        f"(or --config cartpole)")
    return FramePipeline(vector_frame, config.frame_stack, shape, np.float32)


def describe(config):
    """The log line about an aliased id, or None."""
    return resolve_env_id(config.env_id)[2]
