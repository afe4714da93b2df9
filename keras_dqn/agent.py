"""`Agent`: the thesis's agent class (chapter 5.3) with a compact replay memory.

The thesis kept a Python list of dicts of whole stacks (about 56 KB per transition, O(n)
`pop(0)`); here every frame is stored once in a preallocated circular buffer (`ReplayMemory`).
Epsilon is a pure function of the step counter, so a resumed run continues the same schedule.
"""
import numpy as np

from keras_dqn.augmentation import draw_intensities, draw_shifts
from keras_dqn.batch import Batch
from keras_dqn.config import Config
from keras_dqn.errors import TrainingError
from keras_dqn.learner import LearnerThread
from keras_dqn.network import DeepQNetwork
from keras_dqn.replay_memory import MultiLaneMemory, PrioritizedReplayMemory, ReplayMemory


class Agent:
    def __init__(self, total_action, learning_rate=None, input_dimension=None, batch_size=None,
                 discount_factor=None, memory_size=None, epsilon=None, epsilon_decay=None,
                 load_path=None, config=None, frame_dtype=np.uint8, observation_bounds=None,
                 exploration=None, builders=None):
        """The thesis's arguments, each defaulting to `config`'s value (the thesis's
        constants when no config is given). `exploration(config, total_action)` gives the
        probabilities of the random actions (None: uniform); `builders` are network builders
        beyond the core's (a plug-in's)."""
        self.config = config = (config or Config()).given(
            learning_rate=learning_rate, batch_size=batch_size, discount_factor=discount_factor,
            memory_size=memory_size, epsilon=epsilon, epsilon_decay=epsilon_decay)
        self.total_action = int(total_action)
        self.input_dimension = tuple(input_dimension or config.input_dims)
        self.epsilon = config.epsilon
        self.rng = np.random.default_rng(config.seed)
        # tests and evaluations draw from their own generator: playing them never changes
        # what training draws next
        self.test_rng = np.random.default_rng(None if config.seed is None else config.seed + 1)
        self.prioritized = config.replay == "prioritized"
        self.tickets = []  # prioritized: the sampled bursts whose TD errors are not back yet
        self.memory = self._replay_memory(frame_dtype)
        self.random_weights = exploration(config, self.total_action) if exploration else None
        self.step_count = 0  # environment steps taken while training
        self.training_count = 0  # gradient steps taken (the thesis's count of learn())
        self.networks = DeepQNetwork(self.total_action, input_dimension=self.input_dimension,
                                     load_path=load_path, config=config,
                                     input_dtype=np.dtype(frame_dtype).name,
                                     observation_bounds=observation_bounds, builders=builders)
        threaded = config.learner_thread and not config.deterministic
        self.learner = LearnerThread(self.networks, keep_errors=self.prioritized) if (
            threaded and self.networks.actor is not None) else None

    def _replay_memory(self, frame_dtype):
        config = self.config
        stacked = config.frame_stack > 1
        frame_shape = self.input_dimension[1:] if stacked else self.input_dimension
        shape = dict(n_step=config.n_step, gamma=config.discount_factor)
        if config.num_envs > 1:
            return MultiLaneMemory(config.memory_size, frame_shape, frame_dtype,
                                   config.frame_stack, self.rng, config.num_envs, **shape)
        if self.prioritized:
            return PrioritizedReplayMemory(
                config.memory_size, frame_shape, frame_dtype, config.frame_stack, self.rng,
                alpha=config.priority_alpha, epsilon=config.priority_epsilon, **shape)
        return ReplayMemory(config.memory_size, frame_shape, frame_dtype, config.frame_stack,
                            self.rng, **shape)

    def _newest_frame(self, state):
        return state[-1] if self.config.frame_stack > 1 else state

    def store_transition(self, state, action, reward, next, terminate, truncated=False,
                         episode_end=None, lane=0):
        """Remember one step. Only `next`'s newest frame is written (and `state`'s at an
        episode's first step): the stacks are rebuilt from the frames when sampled.
        `terminate` stops bootstrapping (a lost life may count); `episode_end`, by default
        terminate or truncated, says the game itself is over. `lane` is the env's index."""
        memory = self.memory.lane(lane)
        if not memory.episode_open:
            memory.start_episode(self._newest_frame(state))
        end = (terminate or truncated) if episode_end is None else episode_end
        memory.add(action, reward, self._newest_frame(next), terminate, end)

    def random_action(self, rng=None):
        rng = rng or self.rng
        if self.random_weights is None:
            return int(rng.integers(self.total_action))
        return int(rng.choice(self.total_action, p=self.random_weights))

    def choose_action(self, state, testing=False):
        """Epsilon-greedy; epsilon_test (0.05 in the thesis) when testing."""
        epsilon = self.config.epsilon_test if testing else self.epsilon
        rng = self.test_rng if testing else self.rng
        if rng.random() <= epsilon:
            return self.random_action(rng)
        return self.max_q(state, rng)

    def choose_actions(self, states):
        """Epsilon-greedy for several envs' states: one batched forward pass for the greedy ones."""
        explore = [self.rng.random() <= self.epsilon for _ in states]
        actions = [self.random_action() if e else None for e in explore]
        greedy = [i for i, e in enumerate(explore) if not e]
        if greedy:
            q_values = self.networks.predict(np.stack([states[i] for i in greedy]))
            for i, q in zip(greedy, q_values):
                actions[i] = self._argmax(q)
        return actions

    def max_q(self, state, rng=None):
        """The greedy action, ties broken at random (thesis figure 5.19)."""
        return self._argmax(self.networks.predict(state), rng)

    def _argmax(self, q_values, rng=None):
        if not np.isfinite(q_values).all():
            raise TrainingError(f"non-finite Q-values ({q_values.tolist()}) at step "
                                f"{self.step_count:,}; the last good checkpoint is kept "
                                f"(try a lower learning_rate)")
        best = np.flatnonzero(q_values == q_values.max())
        return int(best[0] if best.size == 1 else (rng or self.rng).choice(best))

    def epsilon_at(self, steps):
        config = self.config
        decayed = max(0, steps - config.epsilon_warmup)
        return max(config.epsilon_min, config.epsilon - config.epsilon_decay * decayed)

    def update_epsilon(self):
        """The thesis's linear decay to its floor, as a function of the step count (after
        epsilon_warmup steps at the start value, where that is set)."""
        self.epsilon = self.epsilon_at(self.step_count)

    def count_step(self):
        """The step clock: one more env step taken while training. Epsilon follows it, and the
        target network syncs on it when target_update_unit counts env steps (as SB3's does)."""
        self.step_count += 1
        self.update_epsilon()
        if self._syncs_on("env_steps") and self.step_count % self.config.target_update_every == 0:
            self.wait()
            self.networks.sync_if_changed()

    def episode_ended(self, episodes):
        """The run's `episodes`-th episode ended: the assignment's per-episode target sync."""
        if self._syncs_on("episodes") and episodes % self.config.target_update_every == 0:
            self.wait()
            self.networks.sync_if_changed()

    def _syncs_on(self, unit):
        return self.config.target_network and self.config.target_update_unit == unit

    def sample_exp_batch(self, times=1):
        """A Batch (batch.py) of `times` minibatches of batch_size transitions, drawn together
        (one vectorised draw): with n-step returns their discounts, with augment=shift the
        moves of s and s' (augmentation.py), with augment_intensity their brightness factors,
        with anneal_steps the returns of the annealed horizon (`horizon`),
        with replay=prioritized their importance-sampling weights (the draw's ticket, to
        update their priorities, goes to `tickets`)."""
        config, count, weights = self.config, times * self.config.batch_size, None
        horizon = self.horizon()
        if self.prioritized:
            parts, weights, ticket = self.memory.sample_prioritized(
                count, self.priority_beta(), minibatches=times, horizon=horizon)
            self.tickets.append(ticket)
        else:
            parts = self.memory.sample(count, horizon)
        shifts = (draw_shifts(self.rng, count, config.augment_pad) if config.augment == "shift"
                  else None)
        intensities = (draw_intensities(self.rng, count, config.augment_intensity)
                       if config.augment_intensity else None)
        return Batch.of(parts, horizon[1], shifts=shifts, weights=weights,
                        intensities=intensities)

    def horizon(self):
        """(n, gamma) of the next burst's returns: n_step and discount_factor, or with
        anneal_steps both annealed exponentially towards anneal_n_step and anneal_discount
        over that many training steps, counted from the last reset (BBF, Schwarzer et al.
        2023): n = n_step (anneal_n_step / n_step)^f, 1 - gamma likewise, f the fraction done."""
        config = self.config
        if not config.anneal_steps:
            return config.n_step, config.discount_factor
        trained = self.training_count % config.reset_every if config.reset_every else \
            self.training_count
        done = min(1.0, trained / config.anneal_steps)
        n = round(config.n_step * (config.anneal_n_step / config.n_step) ** done)
        rest = (1 - config.anneal_discount) / (1 - config.discount_factor)
        return n, 1 - (1 - config.discount_factor) * rest ** done

    def priority_beta(self):
        """replay=prioritized's importance-sampling exponent: priority_beta rising linearly
        to 1 over priority_beta_steps env steps (max_steps by default)."""
        config = self.config
        span = config.priority_beta_steps or config.max_steps
        return config.priority_beta + (1 - config.priority_beta) * min(1.0, self.step_count / span)

    def _update_priorities(self, errors):
        """The TD errors of sampled bursts, in the order they were drawn, as their priorities."""
        for burst in errors:
            self.memory.update_priorities(self.tickets.pop(0), np.ravel(burst))

    def learn(self, times=1):
        """`times` training steps, each on a fresh minibatch (thesis figure 5.20); returns
        their losses. The target syncs on schedule when its interval counts training steps.
        With the learner thread (learner.py) the steps run in the background and this returns
        the losses of the bursts that finished before it."""
        if self.prioritized:
            self.wait()  # the burst in flight's priorities are written before the next draw
        batch, done = self.sample_exp_batch(times), self.training_count
        self.training_count += times
        if self.learner is None:
            losses, errors = self.networks.train_burst(batch, times, done)
            self.networks.weights_updated()
            if self.prioritized:
                self._update_priorities([errors])
            self._reset_if_due(done)
            return losses
        self.learner.submit(batch, times, done)
        self._reset_if_due(done)
        return self.learner.take_losses()

    def _reset_if_due(self, done):
        """reset_every: the last layers reset once training passes each multiple of it (at
        the end of the burst that passes it)."""
        every = self.config.reset_every
        if every and self.training_count // every > done // every:
            self.wait()
            seed = None if self.config.seed is None else self.config.seed + self.training_count
            self.networks.reset_last_layers(self.config.reset_layers, seed)

    def wait(self):
        """Join the learner thread's burst in flight, if any: the networks then hold its
        updates (to save, evaluate or sync them)."""
        if self.learner is not None:
            self.learner.wait()
            if self.prioritized:
                self._update_priorities(self.learner.take_errors())

    def take_losses(self):
        """The losses of the learner thread's bursts joined since `learn` last returned them."""
        return self.learner.take_losses() if self.learner else np.zeros(0, np.float32)

    def gradient_steps_due(self):
        """Gradient steps due after this env step: gradient_steps every train_every steps
        once learn_start transitions are stored (or the memory is full: episode ends take
        slots too, so a learn_start near memory_size is reached that way)."""
        config = self.config
        stored = len(self.memory) >= max(config.learn_start, config.batch_size)
        if not ((stored or self.memory.full) and self.step_count % config.train_every == 0):
            return 0
        return config.gradient_steps_each
