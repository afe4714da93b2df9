"""Report 003: a DQN that drives CarRacing from pixels (`python -m car_racing`). Its code is
the package `keras_dqn/car_racing/` (`processimage`, `car_cnn`, the settings and the preset)."""
from keras_dqn.car_racing import PLUGIN, car_cnn  # noqa: F401
from keras_dqn.car_racing.processimage import processimage  # noqa: F401
