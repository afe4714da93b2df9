"""The core's extension points, filled by packages such as `car_racing` when they are imported.

Each registry maps a setting's value to what the core calls for it. This module imports
nothing heavy (no Gymnasium, no TensorFlow), so a worker process or `config.validate` can use it.
"""
# env_adapter -> make(config, render_mode, for_eval) -> (gym env, FramePipeline)
ENV_ADAPTERS = {}
# network -> module that registers that builder with `network.network_builder` when imported
NETWORK_MODULES = {}
# exploration -> weights(config, total_action) -> probabilities of the random actions, or None
EXPLORATION = {"uniform": lambda config, total_action: None}
# env_adapter -> extra plots drawn with the core's at each plot: plot(run_dir) -> [paths]
RUN_PLOTS = {}
