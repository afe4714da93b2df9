"""The exceptions main turns into one line on stderr: a user mistake (exit 2) and a training
fault (exit 1)."""
import signal


class UserError(Exception):
    """Bad input: a wrong id, path, value or file. The message says what to do."""


class TrainingError(Exception):
    """Training cannot go on (a non-finite loss or Q-value); the last good checkpoint is kept."""


def check_losses(losses, where):
    """TrainingError if a loss of the numpy array `losses` is not finite; `where` says when."""
    import numpy as np  # here: main imports this module before anything else, numpy included
    bad = losses[~np.isfinite(losses)]
    if bad.size:
        raise TrainingError(f"non-finite loss ({float(bad[0])}) {where}; the last good "
                            f"checkpoint is kept (try a lower learning_rate)")


class SecondInterrupt(KeyboardInterrupt):
    """A second Ctrl-C while the first one's checkpoint and stop are under way: stop at once."""


class Terminated(KeyboardInterrupt):
    """SIGTERM before the training loop takes the signals over (during start-up)."""


def _terminated(signum, frame):
    raise Terminated


def stop_on_sigterm():
    """From here until the loop's own handler: SIGTERM unwinds the start-up as Ctrl-C does,
    so the folder it made and its lock file go and a line says so (by default it would kill
    the process where it stands). Only the main thread may set a handler. Returns the handler
    it replaced, or None where it set none."""
    import threading
    if threading.current_thread() is threading.main_thread():
        return signal.signal(signal.SIGTERM, _terminated)
    return None
