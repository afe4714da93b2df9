"""Report 003: a DQN that drives CarRacing from pixels, built on the core.

Importing the package registers its preset (`car_racing`) and its hooks: the env adapter, the
network (imported lazily, with TensorFlow) and the gas-biased exploration. No TensorFlow here.
"""
import config
import hooks

from car_racing import car_dqn

config.PRESETS["car_racing"] = car_dqn.PRESET
hooks.ENV_ADAPTERS["car_racing"] = car_dqn.make_car_env
hooks.NETWORK_MODULES["car_cnn"] = "car_racing.network"
hooks.EXPLORATION["gas"] = car_dqn.gas_weights


def _training_figure(run_dir):
    from car_racing.plot import training_figure  # matplotlib only when a plot is drawn
    return training_figure(run_dir)


hooks.RUN_PLOTS["car_racing"] = _training_figure
