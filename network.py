"""The thesis's `DeepQNetwork` (chapter 5.2): build_network, train, predict, the target model,
RMSprop and MSE by default, `.h5` checkpoints. Its code is `keras_dqn/network.py`."""
from keras_dqn.network import BUILDERS, DeepQNetwork  # noqa: F401
