"""`python -m keras_dqn ...`: the same command as `keras-dqn ...` and `python main.py ...`."""
import sys

from keras_dqn.main import main

if __name__ == "__main__":
    sys.exit(main(prog="python -m keras_dqn"))
