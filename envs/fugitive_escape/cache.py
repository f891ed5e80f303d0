"""A small per-process cache of expensive, read-only map data (terrain, planner fields)."""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

T = TypeVar("T")


class KeyedCache(Generic[T]):
    """Least-recently-used cache: env copies of one map share one object.

    :param maxsize: how many keys to keep.
    """

    def __init__(self, maxsize: int = 4) -> None:
        self.maxsize = maxsize
        self._items: OrderedDict[Hashable, T] = OrderedDict()

    def get(self, key: Hashable, build: Callable[[], T]) -> T:
        """The object for ``key``, built by ``build()`` the first time."""
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key]
        value = build()
        self._items[key] = value
        while len(self._items) > self.maxsize:
            self._items.popitem(last=False)
        return value

    def ensure_capacity(self, n: int) -> None:
        """Keep at least ``n`` keys from now on (an env that plays on ``n`` maps in turn)."""
        self.maxsize = max(self.maxsize, int(n))

    def clear(self) -> None:
        """Forget every cached object."""
        self._items.clear()
