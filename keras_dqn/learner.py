"""`LearnerThread`: the pending gradient steps, trained in a background thread while the loop
acts and steps the envs. TensorFlow releases the GIL while a compiled call runs, so the
training burst and the NumPy actor, the emulator and the replay's bookkeeping share the
cores instead of taking turns.

The agent samples each burst's minibatches itself, in order, and hands them over; the thread
only runs `DeepQNetwork.train_burst`. `wait` joins the burst in flight and refreshes the
actor's copy of the weights: until then the agent acts on the weights from before the burst
(acting one burst behind, as an actor-learner split does). Everything else that touches the
networks (target syncs, checkpoints, evaluations) waits first. Runs with `deterministic`
never use it: their order of operations is the sequential one.
"""
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from keras_dqn.errors import check_losses


class LearnerThread:
    def __init__(self, networks, keep_errors=False):
        """`keep_errors`: keep each burst's TD errors for `take_errors` (prioritized replay)."""
        self.networks, self.keep_errors = networks, keep_errors
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="learner")
        self.running, self.trained_to = None, 0
        self.finished, self.errors = [], []

    def submit(self, batch, minibatches, done):
        """Train `batch` in the thread, once the burst before it has finished."""
        self.wait()
        actor = self.networks.actor
        if actor is not None and actor.stale:
            actor.refresh()  # now: never from weights a burst is changing
        self.trained_to = done + minibatches
        self.running = self.pool.submit(self.networks.train_burst, batch, minibatches, done)

    def wait(self):
        """Join the burst in flight (its error, if any, is raised here) and act on its weights
        from now on."""
        if self.running is None:
            return
        running, self.running = self.running, None
        losses, errors = running.result()
        check_losses(losses, f"by training step {self.trained_to:,}")  # before anything saves
        self.finished.append(losses)
        if self.keep_errors:
            self.errors.append(errors)
        self.networks.weights_updated()
        if self.networks.actor is not None:
            self.networks.actor.refresh()

    def take_losses(self):
        """The losses of the bursts finished since the last call, in order."""
        losses = np.concatenate(self.finished) if self.finished else np.zeros(0, np.float32)
        self.finished = []
        return losses

    def take_errors(self):
        """The TD errors of the bursts joined since the last call, a (K, B) array each."""
        errors, self.errors = self.errors, []
        return errors
