"""Stepping the training environments: one in-process env, or N in parallel worker processes.

Each env has its own frame pipeline and its own episode (and its own lane of the replay memory). `step_async` starts a step
and `step_wait` collects it, so the learner can train while worker processes render. When an
episode ends the lane's env is reset in the same step (Gymnasium's SAME_STEP autoreset): the
step carries the episode's last observation and the next episode's first one.
"""
import functools
from dataclasses import dataclass

import numpy as np


@dataclass
class EnvStep:
    observation: object  # the next state's observation, or a new episode's first one
    reward: float
    terminated: bool
    truncated: bool
    info: dict  # the step's own info (the last step's when the episode ended)
    final_observation: object = None  # set when the episode ended: its last observation
    reset_info: dict = None  # set when the episode ended: the next episode's first info

    @property
    def ended(self):
        return self.terminated or self.truncated

    @property
    def last_observation(self):
        """The observation this step led to: the episode's last one when it ended."""
        return self.final_observation if self.ended else self.observation


def _make(make_env, config, video=None):
    """An env and its pipeline; with `video` ({"folder", "every", "start"}) rendering and
    recording every `every`th game it starts (video.py), finished games held for the loop
    to name."""
    if video is None:
        return make_env(config)
    env, pipeline = make_env(config, render_mode="rgb_array")
    from keras_dqn import video as video_module
    return video_module.EpisodeVideo(env, video["folder"], "train", every=video["every"],
                                     start=video["start"], hold=True), pipeline


def _worker_env(make_env, config, video=None):
    return _make(make_env, config, video)[0]


class VectorEnv:
    """`config.num_envs` envs made by `make_env(config)` (a plug-in's, module-level so that
    spawned workers can import it), each with its own frame pipeline. `video`, if given,
    records lane 0's games (`_make`)."""

    def __init__(self, config, make_env, video=None):
        self.config = config
        self.count = config.num_envs
        env, pipeline = _make(make_env, config, video if self.count == 1 else None)
        self.action_space = env.action_space
        self.observation_space = env.observation_space
        self.pipelines = [pipeline] + [pipeline.copy() for _ in range(self.count - 1)]
        if self.count == 1:
            self.env, self.vector = env, None
        else:
            env.close()
            from gymnasium.vector import AsyncVectorEnv, AutoresetMode
            # spawn: workers must not inherit a forked TensorFlow runtime
            self.env = None
            lane_0 = functools.partial(_worker_env, make_env, config, video)
            others = [functools.partial(_worker_env, make_env, config)] * (self.count - 1)
            self.vector = AsyncVectorEnv([lane_0] + others, context="spawn",
                                         autoreset_mode=AutoresetMode.SAME_STEP)
        self._actions = None

    @property
    def parallel(self):
        return self.vector is not None

    @property
    def pipeline(self):
        return self.pipelines[0]

    def reset(self, seed=None):
        """First observations and infos of every lane (lane i seeded with seed + i)."""
        if self.vector is None:
            observation, info = self.env.reset(seed=seed)
            return [observation], [info]
        observations, infos = self.vector.reset(seed=seed)
        return list(observations), [_lane_info(infos, i) for i in range(self.count)]

    def step_async(self, actions):
        if self.vector is None:
            self._actions = actions
        else:
            self.vector.step_async(np.asarray(actions))

    def step_wait(self):
        if self.vector is None:
            return [self._single_step(self._actions[0])]
        observations, rewards, terminated, truncated, infos = self.vector.step_wait()
        steps = []
        for i in range(self.count):
            info, final, reset_info = _lane_info(infos, i), None, None
            if terminated[i] or truncated[i]:
                final, reset_info = infos["final_obs"][i], info
                info = _lane_info(infos.get("final_info", {}), i)
            steps.append(EnvStep(observations[i], float(rewards[i]), bool(terminated[i]),
                                 bool(truncated[i]), info, final, reset_info))
        return steps

    def _single_step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        final = reset_info = None
        if terminated or truncated:
            final = observation
            observation, reset_info = self.env.reset()
        return EnvStep(observation, float(reward), terminated, truncated, info, final,
                       reset_info)

    def drop_recording(self):
        """Lane 0's game being recorded is not the one that goes on (a resumed game)."""
        if self.env is not None and hasattr(self.env, "drop_recording"):
            self.env.drop_recording()

    def close(self):
        (self.env or self.vector).close()


def _lane_info(infos, i):
    """Lane i's entries of a vector env's batched info dict."""
    out = {}
    for key, values in infos.items():
        if key.startswith("_") or key in ("final_obs", "final_info"):
            continue
        mask = infos.get("_" + key)
        if mask is None or mask[i]:
            value = values[i]
            out[key] = value.item() if isinstance(value, np.generic) else value
    return out
