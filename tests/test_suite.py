"""The generated benchmark suite: deterministic, and every spec parses, is feasible and its optimum completes rounds."""

from __future__ import annotations

import pytest

from ethiplan.bench.suite import generate
from ethiplan.compile import compile_spec
from ethiplan.spec import parse_spec


def check(specs) -> None:
    for s in specs:
        spec = parse_spec(s.text, f"{s.name}.eth")  # raises SpecError if the generator wrote a bad spec
        analysis = compile_spec(spec).analysis
        assert analysis.feasible and analysis.max_satisfaction_probability > 0, s.kind
        cycle = analysis.optimal.cycle
        assert cycle is not None and cycle.rounds >= 1 and cycle.expected_length > 0, s.kind
        h, w = s.size
        assert len(spec.grid.rows) == h and len(spec.grid.rows[0]) == w


def test_same_seed_same_specs_other_seed_other_specs() -> None:
    a, b, c = generate(1, 2, max_size=9), generate(1, 2, max_size=9), generate(2, 2, max_size=9)
    assert [s.text for s in a] == [s.text for s in b]
    assert [s.text for s in a] != [s.text for s in c]
    check(a + c)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_a_whole_suite_is_usable_and_covers_the_kinds(seed) -> None:
    specs = generate(seed, 24)
    check(specs)
    kinds = " ".join(s.kind for s in specs)
    for word in ("G F (a & F b)", "G F d", "prohibition", "conditional", "soft", "8 actions", "slip", "0.99"):
        assert word in kinds, word
