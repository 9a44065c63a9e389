"""Keys for :func:`functools.lru_cache`: what jaxgran caches (models of a packing, compiled
functions) is keyed by content or by structure, not by the objects passed in.

* :class:`ByKey` — an object hashed and compared by a key computed from it (e.g. a packing
  by the digest of its arrays); the cached function reads ``.value``;
* :class:`Unkeyed` — a value passed into a cached function that is no part of its key (e.g.
  the closure that builds what is cached on a miss);
* :func:`digest` — a content key for arrays (shape, dtype and bytes).
"""

from __future__ import annotations

import hashlib
from collections.abc import Hashable
from typing import Any

import numpy as np


class ByKey:
    """``value`` hashed and compared by ``key``."""

    __slots__ = ("key", "value")

    def __init__(self, value: Any, key: Hashable):
        self.value = value
        self.key = key

    def __hash__(self) -> int:
        return hash(self.key)

    def __eq__(self, other) -> bool:
        return isinstance(other, ByKey) and self.key == other.key


class Unkeyed:
    """``value`` carried into a cached call without being part of its key: all are equal."""

    __slots__ = ("value",)

    def __init__(self, value: Any):
        self.value = value

    def __hash__(self) -> int:
        return 0

    def __eq__(self, other) -> bool:
        return isinstance(other, Unkeyed)


def digest(*arrays) -> str:
    """A SHA-1 of the arrays' shapes, dtypes and bytes: a key by content."""
    h = hashlib.sha1()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str((a.shape, a.dtype.str)).encode())
        h.update(a.tobytes())
    return h.hexdigest()
