"""A small reduced ordered BDD package, for propositional equivalence of LTL states.

The translator treats temporal subformulas as Boolean variables; two states
are the same iff their BDDs are the same node (canonical for the fixed
variable order, which is the order variables were first used).
"""

from __future__ import annotations

from typing import Callable

from ethiplan.graphs import reachable

Node = int
FALSE_NODE: Node = 0
TRUE_NODE: Node = 1
_TERMINAL = 1 << 30


class BDD:
    """A shared BDD table: nodes are ints, 0 is false and 1 is true."""

    def __init__(self) -> None:
        self.var: list[int] = [_TERMINAL, _TERMINAL]
        self.lo: list[Node] = [0, 1]
        self.hi: list[Node] = [0, 1]
        self._unique: dict[tuple[int, Node, Node], Node] = {}
        self._ite: dict[tuple[Node, Node, Node], Node] = {}

    def mk(self, v: int, lo: Node, hi: Node) -> Node:
        if lo == hi:
            return lo
        k = (v, lo, hi)
        n = self._unique.get(k)
        if n is None:
            n = len(self.var)
            self.var.append(v)
            self.lo.append(lo)
            self.hi.append(hi)
            self._unique[k] = n
        return n

    def variable(self, v: int) -> Node:
        return self.mk(v, FALSE_NODE, TRUE_NODE)

    def ite(self, f: Node, g: Node, h: Node) -> Node:
        if f == TRUE_NODE:
            return g
        if f == FALSE_NODE:
            return h
        if g == h:
            return g
        if g == TRUE_NODE and h == FALSE_NODE:
            return f
        k = (f, g, h)
        r = self._ite.get(k)
        if r is not None:
            return r
        var = self.var
        v = min(var[f], var[g], var[h])
        f0, f1 = (self.lo[f], self.hi[f]) if var[f] == v else (f, f)
        g0, g1 = (self.lo[g], self.hi[g]) if var[g] == v else (g, g)
        h0, h1 = (self.lo[h], self.hi[h]) if var[h] == v else (h, h)
        r = self.mk(v, self.ite(f0, g0, h0), self.ite(f1, g1, h1))
        self._ite[k] = r
        return r

    def and_(self, f: Node, g: Node) -> Node:
        return self.ite(f, g, FALSE_NODE)

    def or_(self, f: Node, g: Node) -> Node:
        return self.ite(f, TRUE_NODE, g)

    def not_(self, f: Node) -> Node:
        return self.ite(f, FALSE_NODE, TRUE_NODE)

    def implies(self, f: Node, g: Node) -> bool:
        """Whether f -> g is valid."""
        return self.ite(f, g, TRUE_NODE) == TRUE_NODE

    def compose(self, f: Node, sub: Callable[[int], Node], memo: dict[Node, Node]) -> Node:
        """f with every variable v replaced by the BDD ``sub(v)``."""
        if f <= TRUE_NODE:
            return f
        r = memo.get(f)
        if r is None:
            r = self.ite(sub(self.var[f]), self.compose(self.hi[f], sub, memo),
                         self.compose(self.lo[f], sub, memo))
            memo[f] = r
        return r

    def support(self, f: Node) -> set[int]:
        """The variables f depends on."""
        def children(n: Node) -> tuple[Node, ...]:
            return () if n <= TRUE_NODE else (self.lo[n], self.hi[n])

        return {self.var[n] for n in reachable([f], children) if n > TRUE_NODE}

    def cubes(self, f: Node) -> list[list[tuple[int, bool]]]:
        """The paths to true, as lists of (variable, value)."""
        out: list[list[tuple[int, bool]]] = []

        def go(n: Node, path: list[tuple[int, bool]]) -> None:
            if n == FALSE_NODE:
                return
            if n == TRUE_NODE:
                out.append(list(path))
                return
            v = self.var[n]
            path.append((v, True))
            go(self.hi[n], path)
            path[-1] = (v, False)
            go(self.lo[n], path)
            path.pop()

        go(f, [])
        return out
