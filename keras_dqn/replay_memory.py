"""A compact experience replay: each frame is stored once and stacks are rebuilt by index.

Slot i holds one observation frame and, once the next step is known, the action taken from it,
the reward and whether the episode terminated there. The state of slot i is the `history`
frames ending at i; the next state is the one ending at i + 1. A stack that would reach back
before its episode's first frame repeats that first frame, as the thesis's initial state does
(`[obs, obs, obs, obs]`). An episode that ends, terminated or truncated, keeps its last frame in
a slot of its own that is never sampled as a start, so a truncated step still bootstraps from
the real next state while a terminal one does not. With n-step returns a transition is sampled
only once its window is complete: n steps written after it, or a terminal or its episode's end
within them (Dopamine's `invalid_range`); the newest n - 1 of an open episode wait.
"""
import os

import numpy as np

from keras_dqn.errors import UserError
from keras_dqn.sum_tree import SumTree


class ReplayMemory:
    def __init__(self, capacity, frame_shape, frame_dtype, history, rng, n_step=1, gamma=0.99):
        if capacity < 2:
            raise ValueError("replay capacity must be at least 2")
        self.capacity = int(capacity)
        self.history = int(history)
        self.rng = rng
        self.n_step, self.gamma = int(n_step), float(gamma)
        self.frames = np.zeros((self.capacity, *frame_shape), dtype=frame_dtype)
        self.actions = np.zeros(self.capacity, dtype=np.int32)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.terminals = np.zeros(self.capacity, dtype=np.bool_)
        self.starts = np.zeros(self.capacity, dtype=np.bool_)  # first frame of an episode
        self.valid = np.zeros(self.capacity, dtype=np.bool_)  # has a next frame: can be sampled
        self.cursor = 0  # next slot to write
        self.count = 0  # slots written, at most capacity
        self.transitions = 0
        self.episode_open = False
        self.waiting = 0  # the open episode's newest transitions with fewer than n steps after

    @property
    def nbytes(self):
        arrays = (self.frames, self.actions, self.rewards, self.terminals, self.starts, self.valid)
        return sum(a.nbytes for a in arrays)

    @property
    def frame_dtype(self):
        return self.frames.dtype

    def lane(self, i):
        """The memory that env `i` writes to: a single-env memory is its own only lane."""
        if i != 0:
            raise IndexError(f"lane {i} of a single-lane replay memory")
        return self

    def __len__(self):
        """Transitions stored that can be drawn: complete steps, each with its next frame,
        and its n-step window complete."""
        return self.transitions - self.waiting

    @property
    def full(self):
        """Every slot written: from now on each new step replaces the oldest."""
        return self.count == self.capacity

    def _write(self, frame, start):
        i = self.cursor
        self.transitions -= int(self.valid[i])
        self.frames[i] = frame
        self.starts[i] = start
        self.valid[i] = False
        self.terminals[i] = False
        self.cursor = (i + 1) % self.capacity
        self.count = min(self.count + 1, self.capacity)
        return i

    def start_episode(self, frame):
        self.abandon_episode()  # one still open goes no further
        self._write(frame, start=True)
        self.episode_open = True

    def add(self, action, reward, next_frame, terminal, episode_end=None):
        """Record the step taken from the newest frame and the frame it led to. The episode
        ends at a terminal step unless `episode_end` says otherwise (a truncation ends it too,
        a lost life counted as terminal does not). Returns the slots whose n-step windows this
        step completed."""
        last = (self.cursor - 1) % self.capacity
        self.actions[last] = action
        self.rewards[last] = reward
        self.terminals[last] = terminal
        self.transitions += int(not self.valid[last])
        self.valid[last] = True
        self._write(next_frame, start=False)
        ended = terminal if episode_end is None else episode_end
        if ended:
            self.episode_open = False
        return self._complete(last, stop=terminal or ended)

    def _complete(self, last, stop):
        """The waiting slots up to `last` that are complete now: all of them where the return
        stops at `last`, else the oldest once n - 1 wait behind the newest frame."""
        waiting = self.waiting + 1
        done = waiting if stop else max(0, waiting - (self.n_step - 1))
        self.waiting = waiting - done
        return (last + 1 - waiting + np.arange(done)) % self.capacity

    def _stack_indices(self, idx):
        """(B, history) slot indices of the states ending at idx, first frame repeated."""
        offsets = np.arange(1 - self.history, 1)
        window = (idx[:, None] + offsets) % self.capacity
        if self.history == 1:
            return window
        positions = np.arange(self.history)
        # Positions before the newest episode start in the window belong to an older episode:
        # they take that start's frame instead.
        last_start = np.where(self.starts[window], positions, 0).max(axis=1)
        source = np.maximum(positions, last_start[:, None])
        return np.take_along_axis(window, source, axis=1)

    def _sampleable(self, idx):
        """Slots with a next frame outside the stretch around the write head that is never
        drawn: the transitions waiting for their n steps, the newest frame and, once the
        memory is full, the history - 1 oldest, whose stacks would mix newest and oldest data."""
        first = self.cursor - 1 - self.waiting
        size = self.waiting + 1 + (self.history - 1 if self.full else 0)
        return self.valid[idx] & ((idx - first) % self.capacity >= size)

    def sample_indices(self, batch_size):
        if not self.valid.any():
            raise ValueError("the replay memory holds no complete transition yet")
        idx = np.empty(0, dtype=np.int64)
        while idx.size < batch_size:
            draw = self.rng.integers(0, self.count, size=2 * batch_size)
            kept = draw[self._sampleable(draw)]
            if not kept.size and not self._sampleable(np.arange(self.count)).any():
                raise ValueError("no transition in the replay memory can be sampled yet")
            idx = np.concatenate([idx, kept])
        return idx[:batch_size]

    def states(self, idx):
        stacks = self._stack_indices(idx)
        frames = self.frames[stacks]
        return frames[:, 0] if self.history == 1 else frames

    def sample(self, batch_size, horizon=None):
        """(states, actions, rewards, next_states, terminals) as NumPy arrays; with n_step > 1
        the rewards are n-step returns and a sixth array holds each one's discount gamma^k.
        `horizon`, (n, gamma) with n <= n_step, sums n rewards instead (an annealed one)."""
        return self.transitions_at(self.sample_indices(batch_size), horizon)

    def transitions_at(self, idx, horizon=None):
        """`sample`'s arrays for the transitions starting at slots `idx`."""
        if self.n_step > 1:
            returns, next_idx, terminals, discounts = self.n_step_returns(idx, *(horizon or ()))
            return (self.states(idx), self.actions[idx], returns, self.states(next_idx),
                    terminals.astype(np.float32), discounts)
        next_idx = (idx + 1) % self.capacity
        return (self.states(idx), self.actions[idx], self.rewards[idx], self.states(next_idx),
                self.terminals[idx].astype(np.float32))

    def n_step_returns(self, idx, n=None, gamma=None):
        """Sum of up to n (n_step) discounted rewards from each slot, stopping at a terminal
        step or at the episode's last frame (a truncation bootstraps from it); returns
        (returns, index of the state to bootstrap from, terminal, gamma^k for k steps summed).
        Sampled slots never stop at the newest frame of an open episode: those wait
        (`_sampleable`, for n_step, which no smaller n outruns)."""
        n = self.n_step if n is None else min(int(n), self.n_step)
        gamma = self.gamma if gamma is None else float(gamma)
        returns = np.zeros(idx.shape, np.float32)
        discounts = np.ones(idx.shape, np.float32)
        terminal = np.zeros(idx.shape, np.bool_)
        alive = np.ones(idx.shape, np.bool_)
        last = idx.copy()
        for j in range(n):
            slot = (idx + j) % self.capacity
            returns += np.where(alive, discounts * self.rewards[slot], 0.0).astype(np.float32)
            last = np.where(alive, slot, last)
            terminal |= alive & self.terminals[slot]
            discounts = np.where(alive, discounts * gamma, discounts).astype(np.float32)
            alive &= ~self.terminals[slot] & self.valid[(slot + 1) % self.capacity]
        return returns, (last + 1) % self.capacity, terminal, discounts

    # --- persistence: plain arrays, never pickled
    def state_dict(self):
        meta = np.array([self.capacity, self.history, self.cursor, self.count, self.episode_open],
                        dtype=np.int64)
        return {"frames": self.frames, "actions": self.actions, "rewards": self.rewards,
                "terminals": self.terminals, "starts": self.starts, "valid": self.valid,
                "meta": meta}

    ARRAYS = ("frames", "actions", "rewards", "terminals", "starts", "valid")

    def check_state_dict(self, arrays, actions=None):
        """ValueError saying why `arrays` cannot be this memory's (another shape, a count or
        cursor out of range, an action not below `actions`), before anything is loaded."""
        if "meta" not in arrays:  # one lane per env of a run with num_envs > 1
            lanes = {key.partition("_")[0] for key in arrays if key.startswith("lane")}
            raise ValueError(f"saved replay has {len(lanes)} lanes, this run 1")
        if arrays["meta"].shape != (5,):
            raise ValueError(f"its meta has shape {arrays['meta'].shape}, not (5,)")
        capacity, history, cursor, count, episode_open = (int(v) for v in arrays["meta"])
        if capacity != self.capacity or history != self.history:
            raise ValueError(f"saved replay has capacity {capacity} and history {history}, "
                             f"this run {self.capacity} and {self.history}")
        for name in self.ARRAYS:
            mine, saved = getattr(self, name), arrays[name]
            if saved.shape != mine.shape or saved.dtype != mine.dtype:
                raise ValueError(f"saved replay {name} are {saved.shape} {saved.dtype}, this "
                                 f"run {mine.shape} {mine.dtype}")
        if not (0 <= count <= capacity and 0 <= cursor < capacity and episode_open in (0, 1)
                and (count == capacity or cursor == count)):
            raise ValueError(f"its count {count} or cursor {cursor} is out of range")
        taken = arrays["actions"][arrays["valid"]]
        if actions is not None and taken.size and not 0 <= taken.min() <= taken.max() < actions:
            raise ValueError(f"it holds actions outside 0..{actions - 1}")
        if not np.isfinite(arrays["rewards"]).all():
            raise ValueError("it holds a reward that is not a finite number")

    def load_state_dict(self, arrays, actions=None):
        self.check_state_dict(arrays, actions)
        capacity, history, cursor, count, episode_open = (int(v) for v in arrays["meta"])
        for name in self.ARRAYS:
            getattr(self, name)[...] = arrays[name]
        self.cursor, self.count = cursor, count
        self.transitions = int(self.valid.sum())
        self.episode_open = bool(episode_open)
        self.waiting = self._count_waiting() if self.episode_open else 0

    def _count_waiting(self):
        """How many of the newest transitions reach the newest frame in fewer than n steps,
        no terminal between (an open episode's, so no episode end either)."""
        behind = (self.cursor - 1 - np.arange(1, self.n_step)) % self.capacity
        return int(np.cumprod(self.valid[behind] & ~self.terminals[behind]).sum())

    def abandon_episode(self):
        """The open episode will not go on (a resumed run that starts a new one): its newest
        frame, which has no action yet, stays unsampleable, and its waiting transitions end
        there as at a truncation. Returns their slots."""
        self.episode_open = False
        slots = (self.cursor - 1 - self.waiting + np.arange(self.waiting)) % self.capacity
        self.waiting = 0
        return slots


class MultiLaneMemory:
    """One `ReplayMemory` per parallel env (capacity split evenly), so every env's episodes stay
    contiguous; a minibatch draws from the lanes in proportion to what they hold."""

    def __init__(self, capacity, frame_shape, frame_dtype, history, rng, lanes, n_step=1,
                 gamma=0.99):
        self.rng = rng
        self.lanes = [ReplayMemory(capacity // lanes, frame_shape, frame_dtype, history, rng,
                                   n_step, gamma) for _ in range(lanes)]

    def lane(self, i):
        return self.lanes[i]

    def __len__(self):
        return sum(len(lane) for lane in self.lanes)

    @property
    def full(self):
        return all(lane.full for lane in self.lanes)

    @property
    def nbytes(self):
        return sum(lane.nbytes for lane in self.lanes)

    @property
    def frame_dtype(self):
        return self.lanes[0].frame_dtype

    @property
    def episode_open(self):
        return any(lane.episode_open for lane in self.lanes)

    def sample(self, batch_size, horizon=None):
        sizes = np.array([len(lane) for lane in self.lanes], dtype=np.float64)
        counts = self.rng.multinomial(batch_size, sizes / sizes.sum())
        parts = [lane.sample(int(n), horizon) for lane, n in zip(self.lanes, counts) if n]
        order = self.rng.permutation(batch_size)  # a burst's minibatches mix the lanes
        return tuple(np.concatenate(arrays)[order] for arrays in zip(*parts))

    def state_dict(self):
        return {f"lane{i}_{key}": value for i, lane in enumerate(self.lanes)
                for key, value in lane.state_dict().items()}

    def load_state_dict(self, arrays, actions=None):
        names = {key.partition("_")[0] for key in arrays if key.startswith("lane")}
        if len(names) != len(self.lanes):
            raise ValueError(f"saved replay has {len(names)} lanes, this run {len(self.lanes)}")
        parts = [{key[len(f"lane{i}_"):]: value for key, value in arrays.items()
                  if key.startswith(f"lane{i}_")} for i in range(len(self.lanes))]
        for lane, part in zip(self.lanes, parts):  # every lane checked before any is loaded
            lane.check_state_dict(part, actions)
        for lane, part in zip(self.lanes, parts):
            lane.load_state_dict(part, actions)


class PrioritizedReplayMemory(ReplayMemory):
    """Proportional prioritization (Schaul et al. 2016) over the same slots: transition i is
    drawn with probability P(i) = p_i / sum p, p_i = (|TD error| + epsilon)^alpha, and a new one
    enters at the largest priority so far once its n-step window is complete. The priorities
    live in a sum tree over slot indices (sum_tree.py: 16 bytes a slot beside the frames); a
    slot that cannot be sampled (no next frame yet, a stack that would cross the write cursor,
    or fewer than n steps after it in an open episode) has priority 0."""

    def __init__(self, capacity, frame_shape, frame_dtype, history, rng, n_step=1, gamma=0.99,
                 alpha=0.6, epsilon=1e-6):
        super().__init__(capacity, frame_shape, frame_dtype, history, rng, n_step, gamma)
        self.alpha, self.epsilon = float(alpha), float(epsilon)
        self.tree = SumTree(self.capacity)
        self.max_priority = 1.0
        self.writes = 0  # slots written in all: which sampled slots were rewritten since

    @property
    def nbytes(self):
        return super().nbytes + self.tree.nbytes

    def _write(self, frame, start):
        self.writes += 1
        return super()._write(frame, start)

    def _closed(self, i):
        """The slots that slot i's write leaves unsampleable: i itself (no next frame yet)
        and the next history - 1, whose stacks now cross the cursor."""
        return np.arange(i, i + min(self.history, self.capacity)) % self.capacity

    def start_episode(self, frame):
        super().start_episode(frame)
        self.tree.set(self._closed((self.cursor - 1) % self.capacity), 0.0)

    def add(self, action, reward, next_frame, terminal, episode_end=None):
        completed = super().add(action, reward, next_frame, terminal, episode_end)
        closed = self._closed((self.cursor - 1) % self.capacity)
        # a tiny memory's closed slots can be among the completed: both get 0 then
        entering = np.where(self._sampleable(completed), self.max_priority, 0.0)
        self.tree.set(np.concatenate([completed, closed]),
                      np.concatenate([entering, np.zeros(closed.size)]))
        return completed

    def abandon_episode(self):
        completed = super().abandon_episode()
        if completed.size:
            self.tree.set(completed, np.where(self._sampleable(completed), self.max_priority, 0.0))
        return completed

    def sample_prioritized(self, batch_size, beta, minibatches=1, horizon=None):
        """(`sample`'s arrays, importance-sampling weights, a ticket for `update_priorities`)
        for `minibatches` minibatches of batch_size / minibatches, one after the other. Each
        minibatch takes one draw in each of its equal strata of the priority mass (Schaul's)
        and its weights (N P(i))^-beta over its own largest (as Dopamine normalises)."""
        if self.tree.total <= 0:
            raise ValueError("no transition in the replay memory can be sampled yet")
        size = batch_size // minibatches
        strata = np.arange(size) + self.rng.random((minibatches, size))
        idx = self.tree.find((strata * (self.tree.total / size)).ravel())
        probabilities = self.tree.leaves(idx) / self.tree.total
        weights = ((len(self) * probabilities) ** -beta).reshape(minibatches, size)
        weights /= weights.max(axis=1, keepdims=True)
        return (self.transitions_at(idx, horizon), weights.ravel().astype(np.float32),
                (idx, self.writes))

    def probabilities(self, idx):
        """P(i) of slots `idx`."""
        return self.tree.leaves(np.asarray(idx)) / self.tree.total

    def update_priorities(self, ticket, td_errors):
        """The sampled transitions' new priorities from their TD errors; a slot written again
        since it was sampled, or no longer sampleable, keeps the priority it has now."""
        idx, writes = ticket
        since = min(self.writes - writes, self.capacity)
        first = (self.cursor - since) % self.capacity  # the first slot written since
        # nor do slots the writes since have closed (their stacks now cross the cursor)
        kept = ((idx - first) % self.capacity >= since) & self._sampleable(idx)
        priorities = (np.abs(np.asarray(td_errors, np.float64)) + self.epsilon) ** self.alpha
        idx, priorities = idx[kept], priorities[kept]
        if idx.size:
            self.tree.set(idx, priorities)
            self.max_priority = max(self.max_priority, float(priorities.max()))

    def state_dict(self):
        return {**super().state_dict(), "priorities": self.tree.leaves(np.arange(self.capacity)),
                "priority_meta": np.array([self.max_priority, self.writes], np.float64)}

    def check_state_dict(self, arrays, actions=None):
        super().check_state_dict(arrays, actions)
        if "priorities" in arrays:
            priorities, meta = arrays["priorities"], arrays["priority_meta"]
            if (priorities.shape != (self.capacity,) or meta.shape != (2,)
                    or not (np.isfinite(priorities).all() and priorities.min() >= 0)
                    or not (np.isfinite(meta).all() and meta.min() >= 0)):
                raise ValueError("its priorities are not non-negative numbers, one a slot")

    def load_state_dict(self, arrays, actions=None):
        super().load_state_dict(arrays, actions)
        every = np.arange(self.capacity)
        priorities = self.max_priority  # a uniform memory's file: all at the same priority
        if "priorities" in arrays:
            priorities = arrays["priorities"]
            self.max_priority, writes = (float(v) for v in arrays["priority_meta"])
            self.writes = int(writes)
        # an older file gave the waiting n-step transitions a priority too
        self.tree.set(every, np.where(self._sampleable(every), priorities, 0.0))


# the memory a run's replay needs, checked before anything is allocated
def available_memory():
    """Bytes of memory free now, or None where the OS does not say (macOS has no
    SC_AVPHYS_PAGES, Windows no sysconf): the memory check is then skipped, not failed."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def replay_bytes(config, pipeline):
    """Bytes the replay memory of these settings allocates for frames of `pipeline`."""
    frame = pipeline.frame_dtype.itemsize
    for size in pipeline.frame_shape:
        frame *= size
    slots = config.memory_size * (frame + 4 + 4 + 3)  # frame, action, reward, 3 flags
    if config.replay == "prioritized":  # the sum tree: 2 float64 nodes a leaf, 2^k leaves
        slots += 16 << max(0, (config.memory_size - 1).bit_length())
    return slots


def check_memory(config, pipeline):
    needed, free = replay_bytes(config, pipeline), available_memory()
    per = needed / config.memory_size
    print(f"replay memory: {config.memory_size:,} transitions, {needed / 1e9:.3g} GB "
          f"({per:,.0f} bytes each)", flush=True)
    if free is not None and needed > free:
        raise UserError(f"replay memory needs {needed / 1e9:.2f} GB but only {free / 1e9:.2f} GB "
                        f"is free; lower memory_size (--set memory_size=...)")
