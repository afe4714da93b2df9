"""The command: `python main.py ...` in a checkout, `keras-dqn ...` (or `python -m keras_dqn`)
in an installed copy. `cli.py` is the training command line; this adds `sweep` and the plug-in
packages it knows."""
import importlib
import signal
import sys

from keras_dqn.errors import Terminated, stop_on_sigterm

# The plug-ins (report packages) this command knows, by name: each is imported only when its
# preset is named (`--config car_racing`) or its checkpoint loaded, so the core never
# imports a plug-in and a plug-in never imports this file.
PLUGIN_PACKAGES = {"car_racing": "keras_dqn.car_racing"}


def _lazy(package):
    return lambda: importlib.import_module(package).PLUGIN


PLUGINS = {name: _lazy(package) for name, package in PLUGIN_PACKAGES.items()}


def main(argv=None, prog="main.py"):
    argv = sys.argv[1:] if argv is None else argv
    before = stop_on_sigterm()
    try:
        return _dispatch(argv, prog)
    finally:  # an in-process caller gets its own SIGTERM handler back
        if before is not None:
            signal.signal(signal.SIGTERM, before)


def _dispatch(argv, prog):
    try:  # Ctrl-C or SIGTERM while the imports run (seconds on a slow machine): one line too
        from keras_dqn import cli
    except Terminated:
        print("stopped during start-up (SIGTERM); nothing was written", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("stopped during start-up (interrupted); nothing was written", file=sys.stderr)
        return 130
    if argv[:1] == ["sweep"]:  # Ray Tune plays the trials, each `python -m keras_dqn ...`
        from keras_dqn import sweep
        return sweep.main(argv[1:], PLUGINS, "thesis", "keras_dqn", f"{prog} sweep")
    return cli.main(argv, PLUGINS, prog=prog)


def console():
    """`keras-dqn ...`: the installed copy's `python main.py ...`."""
    return main(prog="keras-dqn")
