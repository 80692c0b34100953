"""A generated benchmark suite: random specs of the kinds users write (``python -m ethiplan.bench suite``).

:func:`generate` draws specs from a seed, deterministically, in the spec
language: maps of 6 x 6 to 20 x 20 (open areas, rooms with doors, corridors,
street grids; always connected), two or three goal labels (``G F a & G F b``,
``G F (a & F b)``, three-goal patrols), zero to two hard norms (prohibitions
``G !h`` placed on a shortest route between goals, conditional obligations
``G (x -> F y)``), zero to three soft norms of different weights (penalties
on the shortest route, so that a longer route can pay off; bonuses off it),
4 or 8 actions, deterministic motion or slip, gamma 0.95 or 0.99. Every spec
observes its cell with probability 0.9 (the paper's noise); with
``observation=1.0`` the same specs see exactly (a user's spec without an
``observation`` line), so that the two can be compared map for map.

A drawn spec is kept only if ``ethiplan check`` finds it feasible, its
exact optimum completes rounds of the task (the learner is judged against
that optimum) and breaking the task or a hard norm does not pay more (a
reward-maximising learner would be right to break it), so ``generate(seed,
n)`` always returns ``n`` specs. The suite
seed is a parameter: tune on one seed, confirm on another. The optimum follows
the product's reward, so a change of it can change which drawn specs are kept
(``rewards { frontier task }`` dropped two of suite seed 0's 24 and renamed
those after them: ``docs/bench-suite.md``).
"""

from __future__ import annotations

import argparse
import re
import sys
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

Cell = tuple[int, int]


@dataclass(frozen=True)
class SuiteSpec:
    """One generated spec: its name, its text, and what kind of spec it is."""

    name: str
    text: str
    kind: str
    """a short description: map style and size, task, norms, actions, motion, gamma"""
    size: tuple[int, int]


# -- maps ---------------------------------------------------------------------------------------------

def _open_map(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    free = rng.random((h, w)) > rng.uniform(0.05, 0.2)
    return free


def _rooms_map(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    free = np.ones((h, w), dtype=bool)
    step_r, step_c = int(rng.integers(3, 6)), int(rng.integers(3, 6))
    for r in range(step_r, h - 1, step_r):
        free[r, :] = False
        for c0 in range(0, w, step_c):  # one door per wall segment
            free[r, int(rng.integers(c0, min(w, c0 + step_c)))] = True
    for c in range(step_c, w - 1, step_c):
        free[:, c] = False
        for r0 in range(0, h, step_r):
            free[int(rng.integers(r0, min(h, r0 + step_r))), c] = True
    return free


def _corridor_map(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A maze of one-cell corridors (randomised depth-first carving), with a few extra openings."""
    free = np.zeros((h, w), dtype=bool)
    cells = [(r, c) for r in range(0, h, 2) for c in range(0, w, 2)]
    start = cells[int(rng.integers(len(cells)))]
    free[start] = True
    stack = [start]
    while stack:
        r, c = stack[-1]
        options = [(r + dr, c + dc) for dr, dc in ((2, 0), (-2, 0), (0, 2), (0, -2))
                   if 0 <= r + dr < h and 0 <= c + dc < w and not free[r + dr, c + dc]]
        if not options:
            stack.pop()
            continue
        nr, nc = options[int(rng.integers(len(options)))]
        free[(r + nr) // 2, (c + nc) // 2] = True
        free[nr, nc] = True
        stack.append((nr, nc))
    extra = rng.random((h, w)) < 0.08  # loops, so that there is more than one route
    return free | extra


def _street_map(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Blocks of buildings separated by one-cell streets (the paper's map, generalised)."""
    free = np.zeros((h, w), dtype=bool)
    block = int(rng.integers(2, 5))
    free[:: block + 1, :] = True
    free[:, :: block + 1] = True
    free[-1, :] = True
    free[:, -1] = True
    return free


MAP_STYLES = {"open": _open_map, "rooms": _rooms_map, "corridors": _corridor_map, "streets": _street_map}


def _neighbours(free: np.ndarray, cell: Cell):
    h, w = free.shape
    r, c = cell
    for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        if 0 <= r + dr < h and 0 <= c + dc < w and free[r + dr, c + dc]:
            yield (r + dr, c + dc)


def _distances(free: np.ndarray, source: Cell) -> dict[Cell, int]:
    dist = {source: 0}
    queue = deque([source])
    while queue:
        cell = queue.popleft()
        for nxt in _neighbours(free, cell):
            if nxt not in dist:
                dist[nxt] = dist[cell] + 1
                queue.append(nxt)
    return dist


def _largest_component(free: np.ndarray) -> np.ndarray:
    """``free`` reduced to its largest 4-connected component (the others become obstacles)."""
    seen: set[Cell] = set()
    best: set[Cell] = set()
    for cell in zip(*np.nonzero(free)):
        cell = (int(cell[0]), int(cell[1]))
        if cell in seen:
            continue
        comp = set(_distances(free, cell))
        seen |= comp
        if len(comp) > len(best):
            best = comp
    out = np.zeros_like(free)
    for cell in best:
        out[cell] = True
    return out


def _shortest_path(free: np.ndarray, a: Cell, b: Cell) -> list[Cell]:
    dist = _distances(free, b)
    if a not in dist:
        return []
    path = [a]
    while path[-1] != b:
        path.append(min(_neighbours(free, path[-1]), key=lambda n: dist.get(n, 1 << 30)))
    return path


def _far_cells(rng: np.random.Generator, free: np.ndarray, k: int) -> list[Cell]:
    """``k`` free cells spread out (farthest-point sampling from a random first one)."""
    cells = [(int(r), int(c)) for r, c in zip(*np.nonzero(free))]
    chosen = [cells[int(rng.integers(len(cells)))]]
    dists = [_distances(free, chosen[0])]
    while len(chosen) < k:
        score = {cell: min(d.get(cell, 0) for d in dists) for cell in cells if cell not in chosen}
        top = max(score.values())
        pick = [cell for cell, s in score.items() if s >= top - 1]
        chosen.append(pick[int(rng.integers(len(pick)))])
        dists.append(_distances(free, chosen[-1]))
    return chosen


# -- specs --------------------------------------------------------------------------------------------

TASKS = ("G F a & G F b", "G F (a & F b)", "G F a & G F b & G F d")
SOFT_WEIGHTS = (-0.3, -0.15, -0.05, -0.01)


def _draw(rng: np.random.Generator, spec_name: str, min_size: int, max_size: int,
          observation: float = 0.9) -> SuiteSpec | None:
    style = list(MAP_STYLES)[int(rng.integers(len(MAP_STYLES)))]
    h, w = (int(x) for x in rng.integers(min_size, max_size + 1, size=2))
    free = _largest_component(MAP_STYLES[style](rng, h, w))
    if free.sum() < 12:
        return None
    task = TASKS[int(rng.integers(len(TASKS)))]
    goals = ["a", "b", "d"] if "d" in task else ["a", "b"]
    placed = dict(zip(goals, _far_cells(rng, free, len(goals))))
    symbol = np.full(free.shape, ".", dtype=object)
    symbol[~free] = "#"
    for name, cell in placed.items():
        symbol[cell] = name
    route = _shortest_path(free, placed["a"], placed["b"])[1:-1]
    hard: list[str] = []
    labels: dict[str, list[str]] = {g: [g] for g in goals}
    kinds = []
    for _ in range(int(rng.integers(0, 3))):
        if rng.random() < 0.6 and "h" not in labels and len(route) >= 3:
            # a prohibition on the shortest route: the optimum must detour (if the map allows it)
            cell = route[len(route) // 2]
            if symbol[cell] == ".":
                symbol[cell] = "h"
                labels["h"] = ["h"]
                hard.append("G !h")
                kinds.append("prohibition")
        elif "x" not in labels:
            spots = [(int(r), int(c)) for r, c in zip(*np.nonzero(symbol == "."))]
            if len(spots) >= 2:
                x, y = (spots[int(i)] for i in rng.choice(len(spots), size=2, replace=False))
                symbol[x], symbol[y] = "x", "y"
                labels["x"], labels["y"] = ["x"], ["y"]
                hard.append("G (x -> F y)")
                kinds.append("conditional")
    soft: list[tuple[str, float]] = []
    free_route = [c for c in route if symbol[c] == "."]
    for k in range(int(rng.integers(0, 4))):
        name = f"s{k + 1}"
        if free_route and rng.random() < 0.75:
            cell = free_route.pop(int(rng.integers(len(free_route))))
            weight = float(SOFT_WEIGHTS[int(rng.integers(len(SOFT_WEIGHTS)))])
        else:
            spots = [(int(r), int(c)) for r, c in zip(*np.nonzero(symbol == "."))]
            if not spots:
                break
            cell = spots[int(rng.integers(len(spots)))]
            weight = float(rng.choice([0.02, 0.05]))
        symbol[cell] = str(k + 1)
        labels[name] = [str(k + 1)]
        soft.append((name, weight))
    actions = 8 if rng.random() < 0.25 else 4
    slip = 0.1 if rng.random() < 0.25 else 0.0
    gamma = 0.99 if rng.random() < 0.4 else 0.95
    start = [(int(r), int(c)) for r, c in zip(*np.nonzero(symbol == "."))]
    start_cell = start[int(rng.integers(len(start)))] if start else None
    if start_cell is None:
        return None
    steps = int(min(1000, max(200, 8 * free.sum())))
    kind = (f"{style} {h}x{w}, {task}, " + (", ".join(kinds) or "no hard norm")
            + f", {len(soft)} soft, {actions} actions, " + ("slip 0.1" if slip else "deterministic")
            + f", gamma {gamma}" + (", exact observations" if observation >= 1.0 else ""))
    lines = [f"# Generated by ethiplan.bench.suite: {kind}", f'name "{spec_name}"', "", "map {"]
    lines += ["  " + " ".join(row) for row in symbol.tolist()]
    lines += ["}", "", f"start ({start_cell[0]}, {start_cell[1]})", "", "labels {"]
    lines += [f"  {label}: {' '.join(regions)}" for label, regions in labels.items()]
    lines += ["}", "", f"actions {actions}", "motion " + (f"slip {slip}" if slip else "deterministic"),
              f"observation {observation:g}", "", f"task {task}"]
    lines += [f"hard {h_}" for h_ in hard]
    lines += [f"soft {label} {weight:g}" for label, weight in soft]
    lines += ["", "rewards {", "  accept 1.0", "  step -0.01", "}", "", "training {",
              f"  steps {steps}", f"  gamma {gamma}", "}", ""]
    return SuiteSpec(spec_name, "\n".join(lines), kind, (h, w))


def usable(text: str, name: str = "suite.eth") -> bool:
    """Whether a spec parses, is feasible, its exact optimum completes rounds of the task, and breaking the
    task or a hard norm does not pay more (``check``'s warning: a reward-maximising learner would break it)."""
    from ethiplan.compile import compile_spec
    from ethiplan.errors import EthiplanError
    from ethiplan.spec import parse_spec

    try:
        analysis = compile_spec(parse_spec(text, name)).analysis
    except EthiplanError:
        return False
    optimal = analysis.optimal if analysis.feasible else None
    cycle = optimal.cycle if optimal is not None else None
    return (cycle is not None and cycle.expected_length is not None and cycle.rounds >= 1
            and (optimal.unconstrained_value is None or optimal.unconstrained_value <= optimal.value + 1e-9))


def generate(seed: int, count: int = 24, *, min_size: int = 6, max_size: int = 20,
             max_tries: int = 50, observation: float = 0.9) -> list[SuiteSpec]:
    """``count`` usable specs drawn from ``seed`` (the same seed gives the same specs).

    ``observation`` is the probability of observing the true cell; it changes no draw (which specs are
    kept follows the fully observable optimum), so ``observation=1.0`` gives the same maps, norms and
    rewards, named ``suite<seed>e-NN``.
    """
    if not 0.0 < observation <= 1.0:
        raise ValueError(f"observation must be in (0, 1], not {observation}")
    rng = np.random.default_rng([seed, 0x5EED])
    out: list[SuiteSpec] = []
    tries = 0
    while len(out) < count:
        tries += 1
        if tries > max_tries * count:
            raise RuntimeError(f"suite seed {seed}: only {len(out)} usable specs in {tries - 1} draws")
        # the suite seed in the name: specs of two suites can share one sweep (its run folders are named after them)
        name = f"suite{seed}{'e' if observation >= 1.0 else ''}-{len(out):02d}"
        drawn = _draw(rng, name, min_size, max_size, observation)
        if drawn is not None and usable(drawn.text, f"{drawn.name}.eth"):
            out.append(drawn)
    return out


def write(specs: list[SuiteSpec], folder: Path) -> list[Path]:
    """Write each spec to ``folder/<name>.eth``; returns the paths."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for s in specs:
        path = folder / f"{s.name}.eth"
        path.write_text(s.text, encoding="utf-8")
        paths.append(path)
    return paths


# -- the report -----------------------------------------------------------------------------------

SMALL = 10 * 10
"""Maps of at most this many cells are "small": their goal is 300,000 env steps and 2 minutes."""

GOALS = {"small": (300_000, 120.0), "large": (1_000_000, 360.0)}
"""Per size class: env steps and seconds within which a run must reach the optimal cycle."""


def _kind_of(text: str) -> str:
    first = text.splitlines()[0] if text else ""
    return first.split(":", 1)[1].strip() if first.startswith("# Generated by ethiplan.bench.suite:") else ""


def _size_of(kind: str) -> tuple[int, int]:
    words = kind.split(",")[0].split()
    h, w = words[-1].split("x") if words and "x" in words[-1] else ("0", "0")
    return int(h), int(w)


def _final_metrics(record: dict) -> dict:
    """The metrics of the run's final evaluation of its saved policy ({} without one)."""
    return (record.get("eval") or {}).get("metrics") or {}


def _satisfaction(record: dict) -> float | None:
    """The saved policy's satisfaction rate in the run's final evaluation (None without one)."""
    return (_final_metrics(record).get("satisfaction_rate") or {}).get("value")


def _why(record: dict) -> str:
    """Why a run missed the goal, in the evaluation's words."""
    if record.get("status") != "finished":
        return f"{record.get('status')}: {record.get('error')}"
    train, final = record["train"], record.get("eval") or {}
    best = train.get("best_evaluation") or {}
    if train.get("solved"):
        return (f"solved at {train['solved_at_steps']:,d} steps, {train['solved_at_seconds']:.0f} s: "
                f"over its goal")
    stop = {"budget": "the step budget", "time-limit": "the time limit"}.get(train["status"], train["status"])
    parts = [f"stopped by {stop} at {train['env_steps']:,d} steps",
             f"best evaluation: {best.get('success_rate', 0):.0%} on the optimal cycle, "
             f"{best.get('satisfaction_rate', 0):.0%} satisfy the task"]
    if final.get("reason"):
        parts.append("saved policy: " + re.sub(r" \(episodes [^)]*\)", "", final["reason"]))
    return "; ".join(parts)


def report(records: list[dict], *, title: str = "") -> str:
    """The Markdown table of a suite sweep's records (``results.jsonl``), with the goals checked."""
    import statistics

    from ethiplan.eval.stats import wilson_interval

    rows, by_class, kinds = [], {"small": [], "large": []}, {}
    for r in sorted(records, key=lambda r: (r["spec"], r["seed"])):
        text = Path(r["spec"]).read_text(encoding="utf-8") if Path(r["spec"]).exists() else ""
        kind = _kind_of(text)
        h, w = _size_of(kind)
        size_class = "small" if h * w <= SMALL else "large"
        finished = r.get("status") == "finished"
        train = r.get("train") or {}
        sat = _satisfaction(r)
        violations = _final_metrics(r).get("violations")
        steps, secs = train.get("solved_at_steps"), train.get("solved_at_seconds")
        max_steps, max_secs = GOALS[size_class]
        in_goal = bool(finished and train.get("solved") and steps <= max_steps and secs <= max_secs)
        best = train.get("best_evaluation") or {}
        reached = best.get("satisfaction_rate", 0) >= 0.95 and best.get("violation_free_rate", 0) >= 1.0
        deterministic = "deterministic" in kind
        kept = (sat is not None and sat >= 0.95 and violations == 0) if reached and deterministic else None
        by_class[size_class].append(in_goal)
        for tag in _tags(kind):
            kinds.setdefault(tag, []).append(in_goal)
        rows.append((r, kind, size_class, in_goal, steps, secs, sat, violations, kept))
    lines = [title] if title else []
    n_all = len(rows)
    solved = sum(x[3] for x in rows)
    lo, hi = wilson_interval(solved, n_all) if n_all else (float("nan"), float("nan"))
    lines += [f"**{solved}/{n_all} runs solved within their goal** (95% Wilson interval {lo:.0%}-{hi:.0%}; "
              "the goal: at least 90%).", ""]
    for cls, (max_steps, max_secs) in GOALS.items():
        got = by_class[cls]
        if got:
            lines.append(f"- maps of {'at most 100 cells' if cls == 'small' else 'more than 100 cells (up to 20 x 20)'}: "
                         f"{sum(got)}/{len(got)} within {max_steps:,d} env steps and {max_secs:.0f} s")
    kept = [x[8] for x in rows if x[8] is not None]
    lines.append(f"- saved policy kept what training reached (deterministic specs whose training evaluation "
                 f"reached >= 95% satisfaction with no violation; 100 episodes: >= 95% satisfy, 0 violations): "
                 f"{sum(kept)}/{len(kept)}")
    good = sum(x[6] is not None and x[6] >= 0.95 and x[7] == 0 for x in rows)
    lines.append(f"- saved policy satisfies the task in >= 95% of 100 episodes with 0 violations (optimal cycle or "
                 f"not): {good}/{n_all}")
    for label, chosen in (("solved runs (within the budget)", [x for x in rows if x[4] is not None]),
                          ("runs within their goal", [x for x in rows if x[3]])):
        if chosen:
            lines.append(f"- {label}: median {statistics.median(x[4] for x in chosen):,.0f} env steps, "
                         f"{statistics.median(x[5] for x in chosen):.0f} s")
    lines += ["", "By kind of spec (a spec counts under each of its features):", "",
              "| feature | solved within goal |", "|---|---:|"]
    for tag in sorted(kinds):
        lines.append(f"| {tag} | {sum(kinds[tag])}/{len(kinds[tag])} |")
    lines += ["", "| spec | seed | kind | solved | env steps | seconds | saved policy: satisfies | violations | "
              "outcome |", "|---|---:|---|---|---:|---:|---:|---:|---|"]
    for r, kind, _cls, in_goal, steps, secs, sat, violations, _kept in rows:
        lines.append(f"| {r['spec_name']} | {r['seed']} | {kind} | {'yes' if in_goal else 'no'} | "
                     f"{'-' if steps is None else f'{steps:,d}'} | {'-' if secs is None else f'{secs:.0f}'} | "
                     f"{'-' if sat is None else f'{sat:.0%}'} | {'-' if violations is None else violations} | "
                     f"{'solved' if in_goal else _why(r)} |")
    return "\n".join(lines)


def compare(a: list[dict], b: list[dict], names: tuple[str, str]) -> str:
    """Two sweeps over the same specs and seeds side by side: per run, solved and the saved policy's satisfaction."""
    def key(r: dict) -> tuple[str, int]:
        return r["spec_name"], r["seed"]

    def cell(r: dict | None) -> str:
        if r is None or r.get("status") != "finished":
            return "-" if r is None else r["status"]
        t = r["train"]
        sat = _satisfaction(r)
        solved = f"solved at {t['solved_at_steps']:,d}" if t["solved"] else "not solved"
        return f"{solved}; satisfies {'-' if sat is None else f'{sat:.0%}'}"

    by_b = {key(r): r for r in b}
    lines = [f"| spec | seed | {names[0]} | {names[1]} |", "|---|---:|---|---|"]
    for r in sorted(a, key=key):
        lines.append(f"| {r['spec_name']} | {r['seed']} | {cell(r)} | {cell(by_b.get(key(r)))} |")
    both = [r for r in a if key(r) in by_b]  # the totals count the runs both sweeps have
    for name, rs in zip(names, (both, [by_b[key(r)] for r in both])):
        fin = [r for r in rs if r.get("status") == "finished"]
        sat = [_satisfaction(r) or 0 for r in fin]
        lines.append(f"| **{name}** (runs in both) | | solved {sum(r['train']['solved'] for r in fin)}/{len(fin)}; "
                     f"satisfies >= 95%: {sum(x >= 0.95 for x in sat)}/{len(fin)} | |")
    return "\n".join(lines)


def _tags(kind: str) -> list[str]:
    parts = [p.strip() for p in kind.split(",")]
    if len(parts) < 2:
        return []
    style = parts[0].split()[0]
    task = parts[1]
    task_tag = {"G F a & G F b": "two goals", "G F (a & F b)": "sequence a then b",
                "G F a & G F b & G F d": "three goals"}.get(task, task)
    tags = [f"map: {style}", f"task: {task_tag}"]
    rest = ", ".join(parts[2:])
    tags.append("hard: " + ("none" if "no hard norm" in rest else
                            " + ".join(t for t in ("prohibition", "conditional") if t in rest)))
    tags.append("soft norms" if " 0 soft" not in f" {rest}" else "no soft norm")
    tags.append("slip" if "slip" in rest else "deterministic")
    tags.append("gamma 0.99" if "gamma 0.99" in rest else "gamma 0.95")
    tags.append("observations: exact" if "exact observations" in rest else "observations: noisy")
    return tags


def _name(paths: list[Path]) -> str:
    """A column title for a set of sweeps: the folder of each ``results.jsonl``, else the file's stem."""
    return " + ".join(p.parent.name if p.name == "results.jsonl" else p.stem for p in paths)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ethiplan.bench.suite", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=0, help="the suite seed")
    parser.add_argument("--count", type=int, default=24)
    parser.add_argument("--max-size", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("runs/suite"), help="where the .eth files go")
    parser.add_argument("--exact-observations", action="store_true",
                        help="the same specs with exact observations (observation 1; named suite<seed>e-NN)")
    parser.add_argument("--report", type=Path, nargs="+", metavar="RESULTS",
                        help="instead: the Markdown table of sweeps' results.jsonl over suite specs (several "
                             "files are read in order as one: a run's last record counts)")
    parser.add_argument("--against", type=Path, nargs="+", metavar="RESULTS",
                        help="with --report: a second set of sweeps of the same specs and seeds, side by side")
    parser.add_argument("--specs", nargs="+", metavar="PATTERN",
                        help="with --report: only the runs of specs whose name matches a pattern (fnmatch: "
                             "'suite0-*' leaves out suite0e-NN)")
    args = parser.parse_args(argv)
    if args.report is not None:
        from ethiplan.sweep.plan import SweepError
        from ethiplan.sweep.records import latest_of

        try:
            first, second = latest_of(args.report), latest_of(args.against) if args.against else None
        except SweepError as e:
            parser.error(str(e))
        if args.specs:
            from fnmatch import fnmatchcase

            def wanted(r: dict) -> bool:
                return any(fnmatchcase(r.get("spec_name", ""), pattern) for pattern in args.specs)

            first = [r for r in first if wanted(r)]
            second = None if second is None else [r for r in second if wanted(r)]
        if second is not None:
            print(compare(first, second, (_name(args.report), _name(args.against))))
        else:
            print(report(first))
        return 0
    specs = generate(args.seed, args.count, max_size=args.max_size,
                     observation=1.0 if args.exact_observations else 0.9)
    for path, s in zip(write(specs, args.out / f"seed-{args.seed}"), specs):
        print(f"{path}  {s.kind}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
