"""Report 003: a DQN that drives CarRacing from pixels, built on the core.

`PLUGIN` is what this package hands the core's command line: its settings class and preset,
its env, network, exploration rule, reward increment, callbacks and plots. No TensorFlow is
imported here (the network module imports it when a network is built).
"""
from keras_dqn.plugin import Plugin

from keras_dqn.car_racing import best, car_dqn, settings


def car_cnn(inputs, config):
    from keras_dqn.car_racing.network import car_cnn as build  # Keras only once a network is built
    return build(inputs, config)


def training_figure(run_dir):
    from keras_dqn.car_racing.plot import training_figure as draw  # matplotlib only when drawn
    return draw(run_dir)


PLUGIN = Plugin(
    name="car_racing", config_class=settings.CarConfig, presets=settings.PRESETS,
    notes=settings.NOTES,
    onednn_networks=("car_cnn",),
    make_env=car_dqn.make_car_env, networks={"car_cnn": car_cnn},
    exploration=car_dqn.gas_weights, learn_reward=car_dqn.learn_reward,
    plots=(training_figure,), callbacks=best.callbacks)
