"""Train, resume, evaluate and plot a Deep Q-Network agent (the thesis's main.py).

    python main.py                                  # the thesis's run on Ms. Pac-Man
    python main.py --steps 2000                     # 2,000 env steps, then checkpoint
    python main.py --load checkpoints/RUN/checkpoint.h5 --steps 1000   # continue it
    python main.py --load checkpoints/RUN/checkpoint.h5 --evaluate 10  # test it
    python main.py plot checkpoints/RUN             # redraw the plots from log.csv
    python main.py plot RUN_A RUN_B RUN_C --out seeds.png   # mean and spread of several runs
    python main.py --config car_racing              # report 003 (also: python -m car_racing)
    python main.py sweep --config mountain_car --grid learning_rate=4e-3,1e-3 --seeds 3

An installed copy runs the same command as `keras-dqn ...`. The code is the package
`keras_dqn/` (the command line is `keras_dqn/cli.py`); the thesis's own names are importable
from here, as from `network.py` and `agent.py`.
"""
import sys

try:  # Ctrl-C while the imports run (seconds on a slow machine) is one line too
    from keras_dqn.evaluation import evaluate  # noqa: F401  (the thesis's names live here)
    from keras_dqn.main import PLUGINS, main  # noqa: F401
    from keras_dqn.preprocessing import preprocess, shift  # noqa: F401
except KeyboardInterrupt:
    if __name__ != "__main__":
        raise
    print("stopped during start-up (interrupted); nothing was written", file=sys.stderr)
    sys.exit(130)

if __name__ == "__main__":
    sys.exit(main())
