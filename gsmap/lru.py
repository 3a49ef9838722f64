"""A read-only Mapping whose values are loaded on demand and at most `capacity`
kept (least recently used dropped): how the build streams frames and scans so
memory stays bounded however long the drive is."""
from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping
from typing import Generic, TypeVar

from gsmap.errors import InputError

V = TypeVar("V")


class LRUMapping(Mapping, Generic[V]):
    """Read-only Mapping of fixed `keys` -> load(key), keeping the `capacity` most
    recently read values. `decoded` counts the loads (misses)."""

    def __init__(self, keys: list[int], load: Callable[[int], V], capacity: int):
        if capacity < 1:
            raise InputError(f"the frame cache must hold at least 1 frame, got {capacity}")
        self._keys = list(keys)
        self._key_set = set(self._keys)
        self._load = load
        self.capacity = int(capacity)
        self._cache: OrderedDict[int, V] = OrderedDict()
        self.decoded = 0

    def __getitem__(self, key: int) -> V:
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        if key not in self._key_set:
            raise KeyError(key)
        value = self._load(key)
        self.decoded += 1
        self._cache[key] = value
        if len(self._cache) > self.capacity:
            self._cache.popitem(last=False)
        return value

    def __contains__(self, key: object) -> bool:   # without loading (Mapping's default would)
        return key in self._key_set

    def __iter__(self) -> Iterator[int]:
        return iter(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def cached(self) -> list[int]:
        """Keys whose values are held now, least recently used first."""
        return list(self._cache)
