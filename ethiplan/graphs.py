"""Graph algorithms shared by the automata, the model checker and the diagnosis.

Graphs are given implicitly, by a ``successors(v)`` function, so the same
code serves automaton states, product states and BDD nodes. Backward
reachability is :func:`reachable` over predecessors (see :func:`predecessors`).
"""

from __future__ import annotations

from typing import Callable, Hashable, Iterable, TypeVar

Node = TypeVar("Node", bound=Hashable)
Data = TypeVar("Data")


def strongly_connected_components(
    nodes: Iterable[Node], successors: Callable[[Node], Iterable[Node]]
) -> list[list[Node]]:
    """Tarjan's strongly connected components, iteratively, in reverse topological order.

    Args:
        nodes: the roots to start from, in order (every node to be covered).
        successors: ``successors(v)`` -> the targets of v's edges.
    """
    index: dict[Node, int] = {}
    low: dict[Node, int] = {}
    on_stack: set[Node] = set()
    stack: list[Node] = []
    out: list[list[Node]] = []
    for root in nodes:
        if root in index:
            continue
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        work = [(root, iter(successors(root)))]
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(successors(w))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    u = work[-1][0]
                    low[u] = min(low[u], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    out.append(comp)
    return out


def reachable(starts: Iterable[Node], successors: Callable[[Node], Iterable[Node]]) -> list[Node]:
    """Every node reachable from ``starts`` (themselves included), in breadth-first order.

    The order is that of discovery: the starts first (duplicates dropped), then
    each node's successors in the order ``successors`` yields them. Callers that
    number states by this order (e.g. automaton renumbering) rely on it.
    """
    seen: set[Node] = set()
    order: list[Node] = []
    for v in starts:
        if v not in seen:
            seen.add(v)
            order.append(v)
    i = 0
    while i < len(order):
        for w in successors(order[i]):
            if w not in seen:
                seen.add(w)
                order.append(w)
        i += 1
    return order


def predecessors(nodes: Iterable[Node], successors: Callable[[Node], Iterable[Node]]) -> dict[Node, list[Node]]:
    """The reversed graph: ``predecessors(...)[w]`` lists the nodes with an edge to ``w``."""
    preds: dict[Node, list[Node]] = {}
    for v in nodes:
        for w in successors(v):
            preds.setdefault(w, []).append(v)
    return preds


def explore(start: Node, moves: Callable[[Node], Iterable[tuple[Node, Data]]],
            limit: int | None = None) -> tuple[list[Node], list[list[tuple[int, Data]]]] | None:
    """The graph reachable from ``start``, numbered: ``(nodes, edges)``.

    ``nodes[i]`` is the i-th node discovered (breadth-first, ``nodes[0]`` is
    ``start``); ``moves(v)`` yields ``(target, data)`` pairs and ``edges[i]``
    lists them as ``(number of target, data)`` in the same order. Returns None
    when more than ``limit`` nodes would have to be expanded.
    """
    ids = {start: 0}
    nodes = [start]
    edges: list[list[tuple[int, Data]]] = []
    i = 0
    while i < len(nodes):
        if limit is not None and i >= limit:
            return None
        out = []
        for target, data in moves(nodes[i]):
            j = ids.get(target)
            if j is None:
                j = ids[target] = len(nodes)
                nodes.append(target)
            out.append((j, data))
        edges.append(out)
        i += 1
    return nodes, edges
