"""`python -m car_racing ...` from a checkout: report 003's command (`keras_dqn/car_racing/`)."""
import sys

from keras_dqn.car_racing.__main__ import main as command


def main(argv=None):
    return command(sys.argv[1:] if argv is None else argv, prog="python -m car_racing")


if __name__ == "__main__":
    sys.exit(main())
