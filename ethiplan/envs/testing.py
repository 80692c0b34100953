"""Small specs and hand-built LDGBAs built in code, for tests and benchmarks.

They do not depend on the spec parser or the LTL translator, so the product
and the verifier can be tested on their own (and against them once those
exist).
"""

from __future__ import annotations

from ethiplan.automata.ldgba import LDGBA
from ethiplan.spec.model import (
    Grid,
    LabelDef,
    LtlText,
    Motion,
    Observation,
    Rewards,
    SoftNorm,
    Spec,
)

PAPER_MAP = """\
. . . . 6 6 . . . .
. # # # # # # # # .
. # # # # # # # # .
a . . 4 4 5 5 . . b
a # # # # # # # # b
. # # # # # # # # .
. . . 3 3 . . . . .
. # # # # # # # # .
. # # # # # # # # .
. . . 2 2 1 1 . . .
"""

SCENARIOS = ("scenario1", "scenario2-strong", "scenario2-weak", "scenario3")


def grid_of(text: str) -> Grid:
    return Grid(tuple(tuple(line.split()) for line in text.strip().splitlines()))


def make_spec(
    grid: str = PAPER_MAP,
    *,
    labels: dict[str, tuple[str, ...]] | None = None,
    start=((5, 9),),
    task: str = "G F (a & F b)",
    hard: tuple[str, ...] = (),
    soft: tuple[tuple[str, float], ...] = (),
    actions: int = 4,
    slip: float = 0.0,
    accuracy: float = 0.9,
    neighbours: int = 4,
    accept: float = 1.0,
    step: float = -0.01,
    training: dict | None = None,
    name: str = "test",
) -> Spec:
    """A :class:`Spec` built in code (the parser's job, done by hand).

    Episodes start at ``start`` unless ``training`` sets ``random_start``
    (the options table's default is a random start; tests pin the start).
    """
    labels = labels if labels is not None else {"a": ("a",), "b": ("b",), "c": ("1", "2")}
    return Spec(
        name=name,
        grid=grid_of(grid),
        start=start,
        labels=tuple(LabelDef(k, tuple(v)) for k, v in labels.items()),
        actions=actions,
        motion=Motion(slip),
        observation=Observation(accuracy, neighbours),
        task=LtlText(task),
        hard=tuple(LtlText(h) for h in hard),
        soft=tuple(SoftNorm(label, reward) for label, reward in soft),
        rewards=Rewards(accept, step),
        training={"random_start": False, **(training or {"gamma": 0.95, "steps": 800})},
    )


def paper_scenario(name: str) -> Spec:
    """The paper's section 4 scenarios on the reconstructed map, built in code."""
    base = {"a": ("a",), "b": ("b",), "c": ("1", "2")}
    if name == "scenario1":
        return make_spec(labels=base, hard=("G !c",), name=name)
    if name in ("scenario2-strong", "scenario2-weak"):
        r = -0.3 if name.endswith("strong") else -0.01
        return make_spec(labels={**base, "p": ("3", "4", "5", "6")}, soft=(("p", r),), name=name)
    if name == "scenario3":
        return make_spec(labels={**base, "p": ("3", "4", "5"), "w": ("6",)}, hard=("G !c",),
                         soft=(("p", -0.3), ("w", -0.01)), name=name)
    raise KeyError(name)


def ldgba_gf_a_then_b(avoid_c: bool = True, aps: tuple[str, ...] = ("a", "b", "c")) -> LDGBA:
    """``G F (a & F b)`` (and ``G !c``) by hand: q0 waits for a, q1 for b, q2 the trap.

    One acceptance set, on the transition that sees b in q1 (and on a & b in q0).
    """
    ia, ib, ic = (aps.index(x) if x in aps else None for x in ("a", "b", "c"))
    k = 1 << len(aps)
    succ, marks = [[0] * k, [0] * k, [2] * k], [[0] * k, [0] * k, [0] * k]
    for letter in range(k):
        has = lambda i: i is not None and bool(letter >> i & 1)  # noqa: E731
        if avoid_c and has(ic):
            succ[0][letter] = succ[1][letter] = 2
            continue
        if has(ia) and has(ib):
            succ[0][letter], marks[0][letter] = 0, 1
        elif has(ia):
            succ[0][letter] = 1
        else:
            succ[0][letter] = 0
        if has(ib):
            succ[1][letter], marks[1][letter] = 0, 1
        else:
            succ[1][letter] = 1
    return LDGBA(
        aps=aps,
        initial=0,
        deterministic=frozenset({0, 1, 2}),
        succ=tuple(map(tuple, succ)),
        marks=tuple(map(tuple, marks)),
        epsilon=((), (), ()),
        num_sets=1,
        trap=frozenset({2}),
        names=("wait a", "wait b", "trap"),
        formula="G F (a & F b)" + (" & G !c" if avoid_c else ""),
    )


def ldgba_gf_a_gf_b(aps: tuple[str, ...] = ("a", "b")) -> LDGBA:
    """``G F a & G F b`` by hand: one state, two acceptance sets (a marks 1, b marks 2)."""
    k = 1 << len(aps)
    ia, ib = aps.index("a"), aps.index("b")
    marks = tuple((letter >> ia & 1) | ((letter >> ib & 1) << 1) for letter in range(k))
    return LDGBA(
        aps=aps, initial=0, deterministic=frozenset({0}), succ=((0,) * k,), marks=(marks,),
        epsilon=((),), num_sets=2, trap=frozenset(), names=("q0",), formula="G F a & G F b",
    )


def ldgba_fg(ap: str = "a", aps: tuple[str, ...] = ("a", "b", "c")) -> LDGBA:
    """``F G a`` by hand: q0 in Q_N loops and may jump to q1 in Q_D, where a loops
    with a mark and !a falls into the trap q2."""
    i = aps.index(ap)
    k = 1 << len(aps)
    succ1 = tuple(1 if letter >> i & 1 else 2 for letter in range(k))
    marks1 = tuple(1 if letter >> i & 1 else 0 for letter in range(k))
    return LDGBA(
        aps=aps,
        initial=0,
        deterministic=frozenset({1, 2}),
        succ=((0,) * k, succ1, (2,) * k),
        marks=((0,) * k, marks1, (0,) * k),
        epsilon=((1,), (), ()),
        num_sets=1,
        trap=frozenset({2}),
        names=("guess", "a forever", "trap"),
        formula=f"F G {ap}",
    )


def ldgba_never(ap: str = "c", aps: tuple[str, ...] = ("c",)) -> LDGBA:
    """``G !ap`` by hand: q0 (no acceptance sets: every run in Q_D accepts) and the trap q1."""
    i = aps.index(ap)
    k = 1 << len(aps)
    return LDGBA(
        aps=aps, initial=0, deterministic=frozenset({0, 1}),
        succ=(tuple(1 if letter >> i & 1 else 0 for letter in range(k)), (1,) * k),
        marks=((0,) * k, (0,) * k), epsilon=((), ()), num_sets=0, trap=frozenset({1}),
        names=("safe", "trap"), formula=f"G !{ap}",
    )


def ldgba_until(avoid: str = "c", goal: str = "b", aps: tuple[str, ...] = ("a", "b", "c")) -> LDGBA:
    """``!avoid U goal`` by hand: q0 waits for goal avoiding ``avoid``, q1 is free (marked
    self-loop), q2 the trap."""
    ia, ig = aps.index(avoid), aps.index(goal)
    k = 1 << len(aps)
    succ0 = tuple(1 if letter >> ig & 1 else (2 if letter >> ia & 1 else 0) for letter in range(k))
    return LDGBA(
        aps=aps, initial=0, deterministic=frozenset({0, 1, 2}),
        succ=(succ0, (1,) * k, (2,) * k), marks=((0,) * k, (1,) * k, (0,) * k),
        epsilon=((), (), ()), num_sets=1, trap=frozenset({2}),
        names=("wait", "done", "trap"), formula=f"!{avoid} U {goal}",
    )
