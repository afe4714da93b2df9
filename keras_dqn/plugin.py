"""What a plug-in hands the core: `Plugin`, and the core's own (`CORE`: the thesis and the
classic-control presets on any Gymnasium env).

A plug-in is a package that reproduces one report on the core (`car_racing`, report 003): it
builds its pieces and gives them to the command line as one `Plugin`; the core never imports
a plug-in. A checkpoint's settings name their plug-in (under the key `report`, as checkpoints
always have), so `--load` finds the pieces again. Nothing here imports TensorFlow.
"""
import difflib
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from keras_dqn import config
from keras_dqn import environment
from keras_dqn import presets
from keras_dqn.errors import UserError


def uniform_exploration(config, total_action):
    """Random actions drawn uniformly (the probabilities of each: None)."""
    return None


def clipped_reward(config, reward, episode_steps):
    """The reward stored for learning: sign-clipped as the thesis does (clip_rewards), or as
    it is; the logged score never changes."""
    return float(np.sign(reward)) if config.clip_rewards else float(reward)


def standard_callbacks(config, callbacks):
    return callbacks


@dataclass(frozen=True)
class Plugin:
    name: str
    config_class: type
    presets: dict
    # (config, render_mode=None, for_eval=False) -> (gym env, FramePipeline); module-level,
    # so parallel env workers can rebuild it
    make_env: Callable
    # network builders beyond the core's, by the name the setting `network` gives:
    # (inputs, config) -> last hidden tensor
    networks: dict = field(default_factory=dict)
    # (config, total_action) -> probabilities of the random actions, or None for uniform
    exploration: Callable = uniform_exploration
    # (config, reward, steps into the episode) -> the reward stored for learning
    learn_reward: Callable = clipped_reward
    # plots drawn beside the core's, plot(run_dir) -> [paths]
    plots: tuple = ()
    # (config, the core's callbacks) -> the run's callbacks (the plug-in may add or adjust)
    callbacks: Callable = standard_callbacks
    # a line about each preset, for --help
    notes: dict = field(default_factory=dict)
    # its networks (by name) that the NumPy actor acts for and oneDNN trains faster:
    # cpu_kernels=auto turns oneDNN on for them (building.choose_cpu_kernels)
    onednn_networks: tuple = ()


CORE = Plugin("core", config.Config, presets.PRESETS, environment.make_gym_env,
              notes=presets.PRESET_NOTES)


def find(name, plugins):
    """The plug-in named `name` from `plugins` (name -> Plugin, or a function giving one, so
    a package is imported only when named)."""
    if name == CORE.name:
        return CORE
    if name not in plugins:
        raise UserError(f"settings of report {name!r}, which this command does not know; "
                        f"known: {', '.join([CORE.name, *plugins])}")
    entry = plugins[name]
    return entry if isinstance(entry, Plugin) else entry()


def all_plugins(plugins):
    return [CORE, *(find(key, plugins) for key in plugins)]


def presets_help(plugins):
    """The --help lines: every preset of the core and of `plugins`, one line each."""
    found = [(name, plugin) for plugin in all_plugins(plugins) for name in plugin.presets]
    width = max(len(name) for name, _ in found)
    return "\n".join(f"  {name:<{width}}  {plugin.notes.get(name, '')}".rstrip()
                     for name, plugin in found)


def find_preset(name, plugins):
    """(plug-in, preset config) for `--config name`: the core's presets, then the plug-ins'."""
    if name in CORE.presets:
        return CORE, CORE.presets[name]
    found = [find(key, plugins) for key in plugins]
    for plugin in found:
        if name in plugin.presets:
            return plugin, plugin.presets[name]
    known = [*CORE.presets, *(p for plugin in found for p in plugin.presets)]
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    hint = f"did you mean {close[0]}? " if close else ""
    raise UserError(f"--config {name}: unknown preset; {hint}choose one of {', '.join(known)}")
