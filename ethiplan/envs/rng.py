"""A counter-based random number scheme shared by the single and the batched env.

Every environment copy owns a 64-bit key (from its seed) and a counter that
advances once per ``step`` and once per ``reset``. The random bits a copy uses
at counter ``c`` on stream ``k`` are ``mix64(key + (4 c + k) * GOLDEN)``: the
SplitMix64 generator (Steele, Lea and Flood, OOPSLA 2014) read at a computed
position. Because the bits depend only on (key, counter, stream), N copies
stepped together as numpy arrays draw exactly what N single environments
seeded alike draw, without a Python loop and without a generator per copy.

A 64-bit draw is split in two: the high 32 bits decide an event of probability
p (``hi < round(p * 2**32)``), the low 32 bits pick one of k choices
(``(lo * k) >> 32``). Probabilities are thus resolved to 2**-32.
"""

from __future__ import annotations

import numpy as np

MASK64 = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15
M1 = 0xBF58476D1CE4E5B9
M2 = 0x94D049BB133111EB
STREAM_MOTION = 1
STREAM_OBS = 2
STREAM_START = 3
STRIDE = 4  # streams per counter value


def mix64(x: int) -> int:
    """The SplitMix64 output function on a Python int."""
    x &= MASK64
    x = ((x ^ (x >> 30)) * M1) & MASK64
    x = ((x ^ (x >> 27)) * M2) & MASK64
    return x ^ (x >> 31)


def key_of(seed: int) -> int:
    """The 64-bit key of a copy seeded with ``seed`` (any int; taken mod 2**64)."""
    return mix64((int(seed) * GOLDEN + 0x632BE59BD9B4E019) & MASK64)


def draw(key: int, counter: int, stream: int) -> int:
    """The 64 random bits of (key, counter, stream)."""
    return mix64(key + (STRIDE * counter + stream) * GOLDEN)


def threshold(p: float) -> int:
    """The 32-bit threshold of an event of probability ``p``."""
    return min(1 << 32, max(0, round(float(p) * (1 << 32))))


def mix64_array(x: np.ndarray) -> np.ndarray:
    """SplitMix64's output function on a uint64 array, in place; returns ``x``."""
    tmp = x >> np.uint64(30)
    x ^= tmp
    x *= np.uint64(M1)
    np.right_shift(x, np.uint64(27), out=tmp)
    x ^= tmp
    x *= np.uint64(M2)
    np.right_shift(x, np.uint64(31), out=tmp)
    x ^= tmp
    return x
