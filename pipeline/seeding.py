"""Seeds derived from a root seed and a path of keys, so work units are independent of order."""

from __future__ import annotations

import zlib

import numpy as np


def derive_seed(root: int, *keys: int | str) -> int:
    """A 32-bit seed for (root, *keys); strings are hashed stably (crc32), never with hash()."""
    words = [int(root)] + [zlib.crc32(k.encode()) if isinstance(k, str) else int(k) for k in keys]
    return int(np.random.SeedSequence(words).generate_state(1)[0])


def rng_for(root: int, *keys: int | str) -> np.random.Generator:
    return np.random.default_rng(derive_seed(root, *keys))
