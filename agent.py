"""The thesis's `Agent` (chapter 5.3): store_transition, choose_action, update_epsilon,
sample_exp_batch, max_q, learn. Its code is `keras_dqn/agent.py`."""
from keras_dqn.agent import Agent  # noqa: F401
