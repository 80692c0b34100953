"""Tarjan's SCCs against the definition: mutual reachability, in reverse topological order."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from ethiplan.graphs import strongly_connected_components


def _reach(n: int, edges: list[list[int]], v: int) -> set[int]:
    seen, stack = {v}, [v]
    while stack:
        for w in edges[stack.pop()]:
            if w not in seen:
                seen.add(w)
                stack.append(w)
    return seen


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 12).flatmap(lambda n: st.lists(st.lists(st.integers(0, n - 1), max_size=4), min_size=n, max_size=n)))
def test_components_are_the_mutual_reachability_classes(edges: list[list[int]]) -> None:
    n = len(edges)
    reach = [_reach(n, edges, v) for v in range(n)]
    comps = strongly_connected_components(range(n), edges.__getitem__)
    assert sorted(v for c in comps for v in c) == list(range(n))
    for comp in comps:
        for v in comp:
            assert {w for w in range(n) if w in reach[v] and v in reach[w]} == set(comp)
    # Reverse topological order: no edge leads to a component listed later.
    position = {v: k for k, comp in enumerate(comps) for v in comp}
    for v in range(n):
        assert all(position[w] <= position[v] for w in edges[v])
