"""Small thread-safe LRU caches of the dashboard: encoded scenes per trajectory (content-addressed by its
sha256, so an entry never goes stale) and model geometry per model hash (shared by every trajectory of a
scene). A key is computed once even when several requests ask for it together."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Generic, TypeVar

K = TypeVar("K")
V = TypeVar("V")


class LruCache(Generic[K, V]):
    def __init__(self, max_entries: int) -> None:
        self.max_entries = max_entries
        self._entries: OrderedDict[K, V] = OrderedDict()
        self._lock = threading.Lock()
        self._building: dict[K, threading.Lock] = {}
        self.hits = 0
        self.misses = 0

    def get(self, key: K) -> V | None:
        with self._lock:
            value = self._entries.get(key)
            if value is not None:
                self._entries.move_to_end(key)
            return value

    def put(self, key: K, value: V) -> None:
        with self._lock:
            self._entries[key] = value
            self._entries.move_to_end(key)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)

    def get_or_build(self, key: K, build: Callable[[], V]) -> V:
        """The cached value, or `build()`'s (cached); concurrent callers of one key wait for one build."""
        value = self.get(key)
        if value is not None:
            with self._lock:
                self.hits += 1
            return value
        with self._lock:
            gate = self._building.setdefault(key, threading.Lock())
        try:
            with gate:
                value = self.get(key)
                if value is None:
                    with self._lock:
                        self.misses += 1
                    value = build()  # an exception caches nothing: the next caller tries again
                    self.put(key, value)
                else:
                    with self._lock:
                        self.hits += 1
        finally:
            with self._lock:
                self._building.pop(key, None)
        return value

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)
