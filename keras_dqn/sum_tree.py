"""`SumTree`: each node the sum of its two children, the leaves one priority per replay slot,
so a draw proportional to priority is a descent from the root (log2 of the slots' count
steps), done for a whole batch at once. Parents are recomputed from their children on every
update, so the sums never drift.
"""
import numpy as np


class SumTree:
    def __init__(self, capacity):
        self.size = 1 << max(0, int(capacity - 1).bit_length())  # leaves: a power of two
        self.nodes = np.zeros(2 * self.size, np.float64)  # root at 1, leaf i at size + i

    @property
    def nbytes(self):
        return self.nodes.nbytes

    @property
    def total(self):
        return float(self.nodes[1])

    def leaves(self, idx):
        return self.nodes[self.size + np.asarray(idx)]

    def set(self, idx, values):
        pos = np.asarray(idx, np.int64) + self.size
        self.nodes[pos] = values
        pos = pos // 2
        while pos.size and pos[0] > 0:  # a parent met twice gets the same sum twice
            self.nodes[pos] = self.nodes[2 * pos] + self.nodes[2 * pos + 1]
            pos = pos // 2

    def find(self, mass):
        """The leaf in which each cumulative `mass` (0 <= mass < total) falls: never an empty
        one, as each step keeps the mass below its node's sum (rounding could push it out)."""
        pos = np.ones(np.shape(mass), np.int64)
        mass = np.minimum(np.asarray(mass, np.float64), np.nextafter(self.nodes[pos], 0))
        while pos.size and pos[0] < self.size:  # every descent is at the same depth
            left = 2 * pos
            right = mass >= self.nodes[left]
            mass = np.where(right, mass - self.nodes[left], mass)
            pos = np.where(right, left + 1, left)
            mass = np.minimum(mass, np.nextafter(self.nodes[pos], 0))
        return pos - self.size
