"""keras-dqn: Deep Q-Network agents for Gymnasium in Keras 3, the machinery under the thesis's
top-level `main.py`, `network.py` and `agent.py` and report 003's `car_racing/`.

Nothing is imported here, so `import keras_dqn.config` costs no TensorFlow import.
"""
__version__ = "0.3.0"
