"""Sweeps: many configurations and seeds of one preset from one command, as trials on Ray Tune.

    python main.py sweep --config mountain_car --grid learning_rate=4e-3,1e-3 --seeds 3
    python main.py sweep --config cartpole_zoo --samples 8 --grid learning_rate=log:1e-4..1e-2
    python main.py sweep --resume SWEEP_DIR

Each trial is an ordinary run (`python -m keras_dqn ARGS`, a process of its own) in its own folder
under the sweep folder, so any trial can be resumed, evaluated or plotted with the usual
commands. Ray Tune places the trials: on this machine by default (Ray started inside this
process, as many at once as the cores allow), or on a running cluster with --address. The
trials are drawn once, into SWEEP/sweep.json, so --resume plays exactly the unfinished ones,
each from its own checkpoint.

`plan` draws and checks the trials, `trial` plays one (in a Ray worker), `summary` makes the
table and the figure, `command` is the command line and the Ray driver. Neither Ray nor
TensorFlow is imported before the arguments are known good.
"""
from keras_dqn.sweep.command import command, main  # noqa: F401
