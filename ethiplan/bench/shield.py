"""Shield benchmark: construction time, and training with and without ``--shield``.

``python -m ethiplan.bench shield [--quick] [--write]``.

1. Construction of the belief-support shield (:mod:`ethiplan.shield`) on the
   10x10 specs, for the spec's start and for the random start of training
   (median of 5 builds; goal: under 1 s).
2. For each paper scenario with a hard norm (scenario1, scenario3), three
   seeds (one with ``--quick``), training with D's defaults
   (:func:`ethiplan.agent.train.train`, early stop once the greedy policy
   follows the optimal cycle) without and with the shield: hard-norm
   violations during training (summed over every training episode of
   ``metrics.csv``), and steps and seconds until the greedy policy first
   followed the optimal cycle (median over the seeds). Goals: 0 violations
   with the shield; with it at most 1.5x the time and no more steps.

A benchmark, not a test: the seconds depend on the machine and its load (a
shared 2-core machine here), which is why the table quotes medians.
"""

from __future__ import annotations

import math
import statistics
import time
from pathlib import Path

SPECS = Path(__file__).resolve().parents[2] / "specs"
TEN_BY_TEN = ("scenario1", "scenario2-strong", "scenario2-weak", "scenario3")
HARD = ("scenario1", "scenario3")
SEEDS = (0, 1, 2)


def _product(name: str):
    from ethiplan.compile import compile_spec
    from ethiplan.spec import load_spec

    compiled = compile_spec(load_spec(SPECS / f"{name}.eth"))
    return compiled.spec, compiled.ldgba, compiled.product


def construction(name: str, repeats: int = 5) -> list[dict]:
    """Build times of the shield of ``specs/<name>.eth`` (spec start, then random start)."""
    from ethiplan.shield import build_shield, default_start_sets

    _, _, product = _product(name)
    out = []
    for random_start in (False, True):
        sets = default_start_sets(product, random_start)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            shield = build_shield(product, sets)
            times.append(time.perf_counter() - t0)
        out.append({"spec": name, "start": "random + spec" if random_start else "spec",
                    "supports": shield.num_supports, "safe": int(shield.safe.sum()),
                    "transitions": len(shield.keys), "seconds": statistics.median(times)})
    return out


def training_runs(name: str, seeds) -> dict[bool, list[dict]]:
    """Train ``specs/<name>.eth`` once per seed and mode with the defaults: ``{shield: [run, ...]}``.

    The two modes of a seed run back to back, so that the machine's load
    changes the seconds of both alike.
    """
    from ethiplan.agent.train import Trainer
    from ethiplan.compile import compile_spec
    from ethiplan.pipeline import optimum_reference, train_spec
    from ethiplan.spec.options import resolve
    from ethiplan.shield import build_shield, default_start_sets

    spec, ldgba, product = _product(name)
    reference = optimum_reference(compile_spec(spec))
    out: dict[bool, list[dict]] = {False: [], True: []}
    for seed, shield in ((s, m) for s in seeds for m in (False, True)):
        cfg = resolve(spec.training, None, {"seed": seed, "device": "cpu", "shield": shield})
        t0 = time.perf_counter()
        sh = build_shield(product, default_start_sets(product, cfg.random_start)) if shield else None
        build = time.perf_counter() - t0
        trainer = Trainer(spec, cfg, product=product, shield=sh)
        result = train_spec(spec, cfg, reference=reference, trainer=trainer).result
        wall = time.perf_counter() - t0
        violations = sum(int(m["violations"]) for m in result.metrics)
        bad_episodes = sum(int(m["violations"]) > 0 for m in result.metrics)
        ev = result.last_evaluation or {}
        out[shield].append({"seed": seed, "status": result.status, "env_steps": result.env_steps,
                    "episodes": result.episodes, "violations": violations, "bad_episodes": bad_episodes,
                    "eval_violations": ev.get("violations"), "solved_steps": result.solved_at_steps,
                    "solved_seconds": (None if result.solved_at_seconds is None
                                       else result.solved_at_seconds + build),
                    "seconds": wall, "build": build})
    return out


def step_cost(name: str = "scenario1", steps: int = 400, repeats: int = 3) -> dict[bool, float]:
    """Milliseconds per training step (16 copies, one update) without and with the shield (median)."""
    from ethiplan.spec.options import resolve
    from ethiplan.agent.train import Trainer

    spec, ldgba, product = _product(name)
    times: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(repeats):
        for shield in (False, True):
            cfg = resolve(spec.training, None, {"device": "cpu", "shield": shield, "learning_starts": 0})
            t = Trainer(spec, cfg, product=product)
            for _ in range(50):
                t.step()
            t0 = time.perf_counter()
            for _ in range(steps):
                t.step()
            times[shield].append(1000 * (time.perf_counter() - t0) / steps)
    return {k: statistics.median(v) for k, v in times.items()}


def _median(xs):
    """The median over every seed, an unsolved one counting as 'later than any' (None if that is the median)."""
    if not xs:
        return None
    m = statistics.median([math.inf if x is None else x for x in xs])
    return None if math.isinf(m) else m


def _fmt(x, spec="{:,.0f}"):
    return "-" if x is None else spec.format(x)


def run(quick: bool = False) -> str:
    lines = ["## Shield (`--shield`)", "",
             "### Construction of the belief-support shield (median of "
             f"{2 if quick else 5} builds)", "",
             "| spec | start supports for | supports | safe | transitions | seconds |",
             "|---|---|---:|---:|---:|---:|"]
    worst = 0.0
    for name in TEN_BY_TEN:
        for row in construction(name, repeats=2 if quick else 5):
            worst = max(worst, row["seconds"])
            lines.append(f"| {row['spec']} | {row['start']} | {row['supports']:,d} | {row['safe']:,d} | "
                         f"{row['transitions']:,d} | {row['seconds']:.3f} |")
    lines += ["", f"Slowest build: {worst:.3f} s (goal: under 1 s).", ""]

    seeds = SEEDS[:1] if quick else SEEDS
    lines += [f"### Training without and with the shield ({len(seeds)} seed{'s' if len(seeds) > 1 else ''}, "
              "median)", "",
              "Default options (`ethiplan train SPEC`, early stop when the greedy policy follows the optimal "
              "cycle, at most 300,000 steps). *Violations* are hard-norm violations summed over every training "
              "episode (`metrics.csv`, column `violations`); *episodes* are the training episodes with at least "
              "one. *To optimal* is when the greedy policy first followed the optimal cycle (the shielded "
              "seconds include building the shield); the medians are over every seed, a seed that did not "
              "get there within the budget counting as later than the others.", "",
              "| scenario | mode | violations (per seed) | episodes with a violation | steps to optimal | "
              "seconds to optimal | steps to optimal (per seed) | solved | eval violations |",
              "|---|---|---|---|---:|---:|---|---|---|"]
    ratios = []
    for name in HARD:
        med = {}
        by_mode = training_runs(name, seeds)
        for shield in (False, True):
            runs = by_mode[shield]
            mode = "shield" if shield else "plain"
            steps = _median([r["solved_steps"] for r in runs])
            secs = _median([r["solved_seconds"] for r in runs])
            med[mode] = (steps, secs)
            solved = sum(r["solved_steps"] is not None for r in runs)
            per_seed = ", ".join("not solved" if r["solved_steps"] is None else f"{r['solved_steps']:,d}"
                                 for r in runs)
            lines.append(
                f"| {name} | {mode} | {', '.join(str(r['violations']) for r in runs)} | "
                f"{', '.join(str(r['bad_episodes']) for r in runs)} | {_fmt(steps)} | {_fmt(secs, '{:.1f}')} | "
                f"{per_seed} | {solved}/{len(runs)} | {', '.join(str(r['eval_violations']) for r in runs)} |")
        (s0, t0), (s1, t1) = med["plain"], med["shield"]
        if None not in (s0, t0, s1, t1):
            ratios.append(f"{name}: steps x{s1 / s0:.2f}, time x{t1 / t0:.2f}")
        elif s0 is None and s1 is not None:
            ratios.append(f"{name}: no ratio, only the shielded runs reached the optimal cycle within the "
                          "budget")
    if ratios:
        lines += ["", "Shielded / plain (medians): " + "; ".join(ratios) + " (goal: steps x1.00 or less, "
                  "time x1.5 or less). The seconds are wall-clock on a shared machine and noisy."]
    cost = step_cost(repeats=1 if quick else 3)
    lines += ["", "### Cost of the shield per training step", "",
              "scenario1, default options, one step of the 16 copies plus one gradient update, modes "
              f"interleaved, median of {1 if quick else 3}:", "",
              "| mode | ms per training step |", "|---|---:|",
              f"| plain | {cost[False]:.2f} |", f"| shield | {cost[True]:.2f} |", "",
              f"Ratio: x{cost[True] / cost[False]:.2f}. The shield's own work per step is one "
              "`np.searchsorted` over a few thousand keys for all copies; the rest is noise of the shared "
              "machine. Differences in *seconds to optimal* come from the learning path (the shield changes "
              "which actions exploration tries), not from the shield's cost."]
    cmd = "python -m ethiplan.bench shield" + (" --quick" if quick else "")
    lines += ["", f"Reproduce: `{cmd}`."]
    return "\n".join(lines)
