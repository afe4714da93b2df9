"""`Agent`: the thesis's agent class (chapter 5.3) with a compact replay memory.

The thesis kept a Python list of dicts of whole stacks (about 56 KB per transition, O(n)
`pop(0)`); here every frame is stored once in a preallocated circular buffer (`ReplayMemory`).
Epsilon is a pure function of the step counter, so a resumed run continues the same schedule.
"""
import numpy as np

import hooks
from errors import TrainingError
from network import DeepQNetwork
from replay_memory import MultiLaneMemory, ReplayMemory


class Agent:
    def __init__(self, total_action, learning_rate=0.00025, input_dimension=(4, 84, 84),
                 batch_size=32, discount_factor=0.99, memory_size=1024, epsilon=1.0,
                 epsilon_decay=9e-7, load_path=None, config=None, frame_dtype=np.uint8,
                 seed=None, observation_bounds=None):
        from config import Config
        config = (config or Config()).replace(
            learning_rate=learning_rate, batch_size=batch_size, discount_factor=discount_factor,
            memory_size=memory_size, epsilon=epsilon, epsilon_decay=epsilon_decay)
        self.config = config
        self.total_action = int(total_action)
        self.learning_rate = learning_rate
        self.input_dimension = tuple(input_dimension)
        self.discount_factor = discount_factor
        self.epsilon_start = epsilon
        self.epsilon = epsilon
        self.epsilon_decay = epsilon_decay
        self.load_path = load_path
        self.batch_size = batch_size
        self.memory_size = memory_size
        self.rng = np.random.default_rng(seed)
        # tests and evaluations draw from their own generator: playing them never changes
        # what training draws next
        self.test_rng = np.random.default_rng(None if seed is None else seed + 1)
        stacked = config.frame_stack > 1
        frame_shape = self.input_dimension[1:] if stacked else self.input_dimension
        n_step = dict(n_step=config.n_step, gamma=discount_factor)
        if config.num_envs > 1:
            self.memory = MultiLaneMemory(memory_size, frame_shape, frame_dtype,
                                          config.frame_stack, self.rng, config.num_envs, **n_step)
        else:
            self.memory = ReplayMemory(memory_size, frame_shape, frame_dtype,
                                       config.frame_stack, self.rng, **n_step)
        # the exploration hook: probabilities of the random actions (None = uniform)
        self.random_weights = hooks.EXPLORATION[config.exploration](config, self.total_action)
        self.step_count = 0  # environment steps taken while training
        self.training_count = 0  # calls of learn()
        self.last_loss = float("nan")
        self.networks = DeepQNetwork(self.total_action, learning_rate=learning_rate,
                                     input_dimension=self.input_dimension, batch_size=batch_size,
                                     discount_factor=discount_factor, load_path=load_path,
                                     config=config, input_dtype=np.dtype(frame_dtype).name,
                                     observation_bounds=observation_bounds)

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
        return max(self.config.epsilon_min, self.epsilon_start - self.epsilon_decay * steps)

    def update_epsilon(self):
        """One step of the thesis's linear decay to its floor, derived from the step count;
        the target syncs here when its interval counts env steps (as SB3's does)."""
        self.step_count += 1
        self.epsilon = self.epsilon_at(self.step_count)
        if self._syncs_on("env_steps") and self.step_count % self.config.target_update_every == 0:
            self.networks.sync_if_changed()

    def episode_ended(self, episodes):
        """The run's `episodes`-th episode ended: the assignment's per-episode target sync."""
        if self._syncs_on("episodes") and episodes % self.config.target_update_every == 0:
            self.networks.sync_if_changed()

    def _syncs_on(self, unit):
        return self.config.target_network and self.config.target_update_unit == unit

    def sample_exp_batch(self):
        return self.memory.sample(self.batch_size)

    def learn(self):
        """One training step on a sampled minibatch; syncs the target network on schedule."""
        return float(self.learn_burst(1)[-1])

    def learn_burst(self, steps):
        """`steps` training steps on fresh minibatches in one compiled call (sampled together,
        one vectorised draw); returns their losses."""
        batch = self.memory.sample(steps * self.batch_size)
        batches = [part.reshape(steps, self.batch_size, *part.shape[1:]) for part in batch]
        sync = self.config.target_update_every if self._syncs_on("training_steps") else 0
        losses = self.networks.train_burst(batches, sync, self.training_count)
        self.training_count += steps
        self.last_loss = float(losses[-1])
        return losses

    def gradient_steps_due(self):
        """Training steps owed after this env step: gradient_steps every train_every steps
        once learn_start transitions are stored (or the memory is full: episode ends take
        slots too, so a learn_start near memory_size is reached that way)."""
        stored = len(self.memory) >= max(self.config.learn_start, self.batch_size)
        if not ((stored or self.memory.full) and self.step_count % self.config.train_every == 0):
            return 0
        steps = self.config.gradient_steps
        return self.config.train_every if steps == -1 else steps

    def ready_to_learn(self):
        return self.gradient_steps_due() > 0
