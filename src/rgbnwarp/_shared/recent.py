"""A small, thread-safe memory of the last few results of a pure computation.

Used where the same work comes back with the same inputs: the curves a drag does not
change (:mod:`rgbnwarp.constraints.build`), the surface a new light is cast over
(:mod:`rgbnwarp.light.shadows`), the light a batch estimates once per picture and strokes
(:mod:`rgbnwarp.apps.batch`). The keys are the exact inputs (or a digest of them); what a
caller may change must be copied by the caller or stored read-only.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

__all__ = ["Recent"]


class Recent:
    """The last ``size`` values of ``make()`` by key, least recently used forgotten first."""

    def __init__(self, size=8):
        self.size = size
        self._items = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key, make):
        """The remembered value of ``key``, else ``make()`` (remembered; computed outside the
        lock, and an exception remembers nothing)."""
        with self._lock:
            hit = self._items.get(key)
            if hit is not None:
                self._items.move_to_end(key)
                return hit
        value = make()
        with self._lock:
            self._items[key] = value
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return value
