"""Random LTL formulas (like Spot's ``randltl``), for the property tests and the benchmark.

The caller owns the random state: pass an ``np.random.Generator``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ethiplan.ltl import formula as fm
from ethiplan.ltl.formula import Formula

UNARY_OPS = ("!", "X", "F", "G")
BINARY_OPS = ("&", "|", "->", "<->", "xor", "U", "R", "W", "M")
#: the operators spin understands without X (for the differential test)
SPIN_UNARY = ("!", "F", "G")
#: binary operators that spin translates without blowing up (it expands <-> and xor)
SPIN_BINARY = ("&", "|", "->", "U", "R", "W", "M")


def random_formula(rng: np.random.Generator, aps: Sequence[str], size: int,
                   unary: Sequence[str] = UNARY_OPS, binary: Sequence[str] = BINARY_OPS,
                   constants: bool = True) -> Formula:
    """A random formula with exactly ``size`` nodes (as a tree) over ``aps``."""
    if size < 1:
        raise ValueError("random_formula: size must be at least 1")

    def leaf() -> Formula:
        if constants and rng.random() < 0.08:
            return fm.TRUE if rng.random() < 0.5 else fm.FALSE
        return fm.ap(str(aps[int(rng.integers(len(aps)))]))

    def go(n: int) -> Formula:
        if n == 1:
            return leaf()
        if n == 2 or (unary and rng.random() < 0.35):
            op = unary[int(rng.integers(len(unary)))]
            a = go(n - 1)
            return {"!": fm.Not, "X": fm.X, "F": fm.F, "G": fm.G}[op](a)
        op = binary[int(rng.integers(len(binary)))]
        left = int(rng.integers(1, n - 1))
        return fm.binary(op, go(left), go(n - 1 - left))

    return go(size)


def random_lasso(rng: np.random.Generator, aps: Sequence[str], max_prefix: int = 4,
                 max_loop: int = 4) -> tuple[list[frozenset[str]], list[frozenset[str]]]:
    """A random ultimately periodic word (prefix, loop) over the subsets of ``aps``."""

    def letter() -> frozenset[str]:
        return frozenset(a for a in aps if rng.random() < 0.5)

    prefix = [letter() for _ in range(int(rng.integers(0, max_prefix + 1)))]
    loop = [letter() for _ in range(int(rng.integers(1, max_loop + 1)))]
    return prefix, loop
