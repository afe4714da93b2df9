"""Building a run's agent from its settings: TensorFlow imported (quietly) and seeded only
once the settings are known good, the Q-network built with the plug-in's builders and its
exploration rule, and a checkpoint restored into it for a resume or a test."""
import logging
import os
import platform

import numpy as np

from keras_dqn import checkpoint
from keras_dqn.errors import UserError
from keras_dqn.replay_memory import check_memory


# the core's networks whose training oneDNN speeds up; the NumPy actor acts for them, so
# oneDNN's slow batch-1 forward pass is never run (docs/speed.md, "CPU kernels")
ONEDNN_NETWORKS = ("thesis_cnn",)


def on_x86():
    return platform.machine().lower() in ("x86_64", "amd64", "i386", "i686")


def onednn_trains_faster(config, plugin):
    """Whether the run's network is one that oneDNN trains faster (the core's CNN, a plug-in's
    listed ones), what cpu_kernels=auto turns it on for."""
    return config.network in (*ONEDNN_NETWORKS, *plugin.onednn_networks)


def choose_cpu_kernels(setting, convolutional):
    """Set TF_ENABLE_ONEDNN_OPTS for the TensorFlow import to come. auto: oneDNN's kernels for
    a `convolutional` network on x86, where TensorFlow leaves them off on CPUs without
    AVX-512 (they train the CNNs faster there, the MLPs no faster: issue 40); the user's
    environment and TensorFlow's own choice are kept otherwise."""
    if setting == "auto":
        if on_x86() and convolutional:
            os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "1")
        return
    os.environ["TF_ENABLE_ONEDNN_OPTS"] = "1" if setting == "onednn" else "0"


def quiet_tensorflow():
    """Import TensorFlow without its start-up banner: TF_CPP_MIN_LOG_LEVEL set from inside the
    process does not silence it, so stderr is closed for the import alone."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    logging.getLogger("absl").setLevel(logging.ERROR)
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:  # stderr comes back whatever happens, a Ctrl-C right after it was closed included
        os.dup2(null, 2)
        import tensorflow as tf
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)
    tf.get_logger().setLevel("ERROR")
    return tf


def observation_bounds(config, observation_space):
    """The env's observation box for normalize_inputs (None when the setting is off)."""
    if not config.normalize_inputs:
        return None
    low, high = (np.asarray(getattr(observation_space, name, np.inf), dtype=np.float64)
                 for name in ("low", "high"))
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise UserError(f"normalize_inputs: {config.env_id}'s observations have no finite "
                        f"bounds to scale by; set normalize_inputs=0")
    return low, high


def build_agent(plugin, config, pipeline, total_action, observation_space=None):
    """The agent for these settings, with the plug-in's network builders and exploration rule;
    TensorFlow is imported here, quietly, and seeded."""
    choose_cpu_kernels(config.cpu_kernels, onednn_trains_faster(config, plugin))
    tf = quiet_tensorflow()
    import keras
    from keras_dqn.agent import Agent  # imports TensorFlow: only once the settings are known good
    keras.utils.set_random_seed(config.seed)
    if config.deterministic:
        tf.config.experimental.enable_op_determinism()
    bounds = observation_bounds(config, observation_space)
    try:
        return Agent(total_action, input_dimension=pipeline.state_shape, config=config,
                     frame_dtype=pipeline.frame_dtype, observation_bounds=bounds,
                     exploration=plugin.exploration, builders=plugin.networks)
    except UserError:  # the network's own refusal already says what to change
        raise
    except Exception as error:  # Keras refusing the layers these settings make, or memory
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise UserError(f"network={config.network} cannot be built for states "
                        f"{pipeline.state_shape} with these settings ({type(error).__name__}: "
                        f"{reason}); check network, hidden_units, frame_size, frame_stack and "
                        f"memory_size") from None


def prepared_agent(load, plugin, config, meta, env, pipeline, training=True):
    """The agent for `env`, with the checkpoint `load` restored into it when one is given
    (for training: with its replay memory, and its training step traced up front)."""
    total_action = int(env.action_space.n)
    if meta is not None:
        checkpoint.check_fits(load, meta, pipeline.state_shape, total_action, config.env_id)
    if training:
        check_memory(config, pipeline)
    agent = build_agent(plugin, config, pipeline, total_action, env.observation_space)
    if training:
        agent.networks.trace()
    if meta is not None:
        replay_note = checkpoint.restore(load, agent, meta, with_replay=training)
        print(f"resumed {load}: step {agent.step_count:,}, training # "
              f"{agent.training_count:,}, epsilon {agent.epsilon:.4f}"
              + (f"; {replay_note}" if replay_note else ""), flush=True)
    return agent
