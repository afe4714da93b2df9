"""Report 003's best network: RUN/best.h5 by the 100-episode training average (best_by=avg100)."""
import numpy as np

from keras_dqn.callbacks import Callback, Evaluations, keep_if_best


class KeepBestAverage(Callback):
    """best_by=avg100: RUN/best.h5 is the network with the best 100-episode training average
    so far, counted once 100 episodes are in."""

    def on_episode_end(self, loop, game):
        if len(loop.run.scores) >= 100:
            keep_if_best(loop.agent, loop.run, loop.config,
                         float(np.mean(loop.run.scores[-100:])), "best.h5")


def callbacks(config, standard):
    """The core's callbacks, with the best network kept by the training average instead of
    by evaluations when best_by=avg100."""
    if config.best_by != "avg100":
        return standard
    for callback in standard:
        if isinstance(callback, Evaluations):
            callback.keep_best = False
    return standard + [KeepBestAverage()]
