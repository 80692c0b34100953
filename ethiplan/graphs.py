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
# Array versions for large graphs (the model checker's product MDPs): a graph is
# a CSR pair ``(indptr, indices)``; node v's successors are
# ``indices[indptr[v]:indptr[v + 1]]``. Searches expand a whole frontier per
# numpy call, so their Python overhead grows with the graph's depth, not its size.


def csr(src, dst, n: int):
    """The CSR ``(indptr, indices)`` of the edges ``src[i] -> dst[i]`` on nodes ``0..n-1``."""
    import numpy as np  # noqa: PLC0415

    src, dst = np.asarray(src), np.asarray(dst)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
    if len(src) > 1 and not (src[1:] >= src[:-1]).all():
        dst = dst[np.argsort(src, kind="stable")]
    return indptr, dst


def distinct(values, stamp):
    """``values`` without repeats (in no particular order), in O(len(values)).

    ``stamp`` is a scratch integer array as long as the node count; its
    contents are overwritten.
    """
    import numpy as np  # noqa: PLC0415

    pos = np.arange(len(values))
    stamp[values] = pos
    return values[stamp[values] == pos]


def expand(graph, frontier):
    """The successors of every node in ``frontier`` (with repeats)."""
    import numpy as np  # noqa: PLC0415

    indptr, indices = graph
    starts, ends = indptr[frontier], indptr[frontier + 1]
    counts = ends - starts
    total = int(counts.sum())
    if total == 0:
        return indices[:0]
    offset = np.repeat(starts - (np.cumsum(counts) - counts), counts)
    return indices[offset + np.arange(total)]


def reach(graph, starts, allowed=None):
    """A bool mask of the nodes reachable from ``starts`` (within the mask ``allowed``)."""
    import numpy as np  # noqa: PLC0415

    n = len(graph[0]) - 1
    seen = np.zeros(n, dtype=bool)
    stamp = np.empty(n, dtype=np.int64)
    frontier = distinct(np.asarray(starts, dtype=np.int64), stamp)
    if allowed is not None:
        frontier = frontier[allowed[frontier]]
    seen[frontier] = True
    while len(frontier):
        nxt = expand(graph, frontier)
        nxt = nxt[~seen[nxt]]
        if allowed is not None:
            nxt = nxt[allowed[nxt]]
        nxt = distinct(nxt, stamp)
        seen[nxt] = True
        frontier = nxt
    return seen


def has_cycle(src, dst) -> bool:
    """Whether the edges ``src[i] -> dst[i]`` have a cycle (Kahn: strip the nodes no edge enters; a cycle keeps its edges)."""
    import numpy as np  # noqa: PLC0415

    src, dst = np.asarray(src), np.asarray(dst)
    if not len(src):
        return False
    nodes, index = np.unique(np.concatenate([src, dst]), return_inverse=True)
    a, b = index[:len(src)], index[len(src):]
    graph = csr(a, b, len(nodes))
    indegree = np.bincount(b, minlength=len(nodes))
    frontier, stripped = np.flatnonzero(indegree == 0), 0
    while len(frontier):
        out = expand(graph, frontier)
        stripped += len(out)
        np.subtract.at(indegree, out, 1)
        out = np.unique(out)
        frontier = out[indegree[out] == 0]
    return stripped < len(src)


def scc_labels(forward, backward, nodes=None):
    """Strongly connected components of a CSR graph: a label per node (-1 outside ``nodes``).

    Forward-backward decomposition (Fleischer, Hendrickson and Pinar, 2000)
    with trimming: nodes without an edge in from, or out to, another node of
    their part are components on their own; otherwise the forward and
    backward reach of a pivot meet in its component, and the three rest
    parts are decomposed in turn. Product MDPs have a few large components
    and many trivial ones, which suits it. Scratch arrays are shared by all
    parts, so a part costs time in its own size, not the graph's.
    """
    import numpy as np  # noqa: PLC0415

    n = len(forward[0]) - 1
    label = np.full(n, -1, dtype=np.int64)
    inside = np.ones(n, dtype=bool) if nodes is None else np.asarray(nodes, dtype=bool)
    part = np.full(n, -1, dtype=np.int64)
    local = np.zeros(n, dtype=np.int64)
    stamp = np.empty(n, dtype=np.int64)
    mark_f = np.full(n, -1, dtype=np.int64)
    mark_b = np.full(n, -1, dtype=np.int64)
    edge_ids = (forward[0], np.arange(len(forward[1])))
    src_f = np.repeat(np.arange(n), np.diff(forward[0]))

    def search(graph, pivot, pid, mark):
        mark[pivot] = pid
        frontier, found = pivot, [pivot]
        while len(frontier):
            nxt = expand(graph, frontier)
            nxt = nxt[(part[nxt] == pid) & (mark[nxt] != pid)]
            nxt = distinct(nxt, stamp)
            mark[nxt] = pid
            found.append(nxt)
            frontier = nxt
        return np.concatenate(found)

    todo = [np.flatnonzero(inside)]
    next_label = next_part = 0
    while todo:
        S = todo.pop()
        pid = next_part
        next_part += 1
        part[S] = pid
        # trimming: a few rounds of removing nodes with no in- or out-edge inside the part
        for _ in range(8):
            local[S] = np.arange(len(S))
            e = expand(edge_ids, S)
            u, v = src_f[e], forward[1][e]
            keep = (part[v] == pid) & (u != v)
            out_deg = np.bincount(local[u[keep]], minlength=len(S))
            in_deg = np.bincount(local[v[keep]], minlength=len(S))
            trivial = (out_deg == 0) | (in_deg == 0)
            if not trivial.any():
                break
            t = S[trivial]
            label[t] = np.arange(next_label, next_label + len(t))
            next_label += len(t)
            part[t] = -1
            S = S[~trivial]
            if len(S) == 0:
                break
        if len(S) == 0:
            continue
        F = search(forward, S[:1], pid, mark_f)
        B = search(backward, S[:1], pid, mark_b)
        comp = B[mark_f[B] == pid]
        label[comp] = next_label
        next_label += 1
        part[comp] = -1
        for rest in (F[mark_b[F] != pid], B[mark_f[B] != pid], S[(mark_f[S] != pid) & (mark_b[S] != pid)]):
            if len(rest):
                part[rest] = -2  # queued; renumbered when its turn comes
                todo.append(rest)
    return label
