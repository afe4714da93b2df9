"""The thesis's `DeepQNetwork` (chapter 5.2): build_network, train, predict, the target model,
RMSprop and MSE by default, `.h5` checkpoints. Its code is `keras_dqn/network.py` (the learner) and
`keras_dqn/q_network.py` (the Keras model)."""
from keras_dqn.network import DeepQNetwork  # noqa: F401
from keras_dqn.q_network import BUILDERS  # noqa: F401
