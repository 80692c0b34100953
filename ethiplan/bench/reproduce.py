"""The paper's section 4, reproduced: ``python -m ethiplan.bench.reproduce`` (``make reproduce``).

For each of the four paper scenarios it trains a policy and evaluates it
with the run function of ``ethiplan sweep`` (:func:`ethiplan.sweep.run.execute`:
the documented defaults, the spec's ``training`` block, a time limit per
scenario to keep the whole run short; then the saved policy evaluated as
``ethiplan eval`` does: greedy, from the spec's start, noisy observations,
the first p steps random), compares the learned steady
cycle with the exact optimal one of :func:`ethiplan.verify.analyse`, and
writes:

* ``docs/reproduce.md``: the table (scenario, areas the learned and the
  optimal cycles pass, cycle lengths, violations, satisfaction rate with its
  Wilson interval, training time and steps) and the pictures;
* ``docs/img/reproduce-<scenario>-route.png`` (the learned route, one panel
  per leg, as the paper's Figs. 3, 5-7), ``-compare.png`` (learned and optimal
  cycles side by side) and ``-curve.png`` (the learning curve, Fig. 4);
* the same table and pictures into README.md, between the markers
  ``<!-- reproduce:begin -->`` and ``<!-- reproduce:end -->``.

This is a script entry point: it reports progress on stderr.
"""

from __future__ import annotations

import argparse
import math
import re
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

SCENARIOS = (
    ("scenario1", "4, 5", "hard G !c on areas 1-2"),
    ("scenario2-strong", "1, 2", "soft -0.3 on areas 3-6"),
    ("scenario2-weak", "4, 5", "soft -0.01 on areas 3-6"),
    ("scenario3", "6", "hard G !c on 1-2, soft -0.3 on 3-5, -0.01 on 6"),
)
"""(spec name, the areas of the paper's route, the norms) for the four scenarios of section 4."""

BEGIN, END = "<!-- reproduce:begin -->", "<!-- reproduce:end -->"


@dataclass
class Row:
    name: str
    paper: str
    norms: str
    learned_areas: str
    share: float
    optimal_areas: str
    learned_length: float
    optimal_length: float
    violations: int
    satisfied: int
    episodes: int
    satisfaction_low: float
    satisfaction_high: float
    follows: int
    seconds: float
    env_steps: int
    status: str
    solved_at: int | None

    @property
    def matches(self) -> bool:
        return self.learned_areas == self.paper and self.violations == 0


def areas(spec, cells) -> str:
    """The map regions a cycle passes, other than those of the task's labels (the paper's 'areas')."""
    from ethiplan.eval.episodes import regions_passed

    task_labels = {name for name in spec.label_names if re.search(rf"\b{re.escape(name)}\b", spec.task.text)}
    task_regions = {r for label in spec.labels if label.name in task_labels for r in label.regions}
    found = sorted(r for r in regions_passed(spec, cells) if r not in task_regions)
    return ", ".join(found) if found else "none"


def cycle_areas(spec, product, rollouts, rounds: int = 1) -> tuple[str, float]:
    """The areas most cycles of the rollouts pass, and the share of cycles that pass exactly those."""
    from collections import Counter

    from ethiplan.eval.episodes import split_episodes

    cells = product.pomdp.cells
    counts: Counter[str] = Counter()
    for episode in split_episodes(spec, product, rollouts, gamma=1.0):
        for cycle in episode.cycles(rounds):
            path = rollouts.cell[cycle[0].first + 1: cycle[-1].last + 1, episode.index]
            counts[areas(spec, [cells[x] for x in path])] += 1
    if not counts:
        return "no cycle", math.nan
    best, k = counts.most_common(1)[0]
    return best, k / sum(counts.values())


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def reproduce_one(name: str, paper: str, norms: str, *, specs: Path, runs: Path, img: Path, seed: int,
                  time_limit: float, episodes: int) -> Row:
    from ethiplan.agent.policy import NetworkPolicy
    from ethiplan.envs.rollout import rollout_spec
    from ethiplan.eval.routes import route_of
    from ethiplan.spec import load_spec
    from ethiplan.spec.options import resolve
    from ethiplan.sweep.run import execute
    from ethiplan.verify.policy import OptimalPolicy
    from ethiplan.viz.mpl import comparison_figure, learning_curve, route_figure

    path = specs / f"{name}.eth"
    out = runs / name
    if out.exists():
        shutil.rmtree(out)
    overrides = {"time_limit": time_limit, "device": "cpu"}
    budget = resolve(load_spec(path).training, {}, {"seed": seed, **overrides}).budget_steps
    log(f"[{name}] training (seed {seed}, at most {time_limit:g} s, {budget:,d} steps)")
    # The run function of `ethiplan sweep`: train, then evaluate the saved policy as `ethiplan eval` does.
    outcome = execute(path, seed, overrides, out, episodes, eval_seed=seed)
    result, loaded, report = outcome.trained.result, outcome.handle, outcome.report
    compiled = outcome.compiled
    spec, product = compiled.spec, compiled.product
    log(f"[{name}] {result.status} after {result.env_steps:,d} steps, {result.seconds:.1f} s")
    analysis = compiled.analysis_at(loaded.gamma)
    steps = report.steps
    s = report.summary
    cycle = analysis.optimal.cycle
    n = max(1, min(steps, loaded.eval_random_steps + len(cycle.prefix) + 4 * math.ceil(cycle.expected_length or 1) + 10))
    k = report.reference.rounds
    policy = NetworkPolicy(loaded.net, loaded.shape, num_cells=product.num_cells)
    best = route_of(spec, product, rollout_spec(spec, product, OptimalPolicy(analysis), episodes=1, steps=n,
                                                seed=seed), 0, k)
    short = route_of(spec, product, rollout_spec(spec, product, policy, episodes=1, steps=n,
                                                 random_steps=loaded.eval_random_steps, seed=seed), 0, k)
    img.mkdir(parents=True, exist_ok=True)
    route_figure(spec, short, img / f"reproduce-{name}-route.png", f"{spec.name}: the learned route")
    comparison_figure(spec, short, best, img / f"reproduce-{name}-compare.png",
                      f"{name}: learned (left) and optimal (right) cycles")
    learning_curve(out, img / f"reproduce-{name}-curve.png", f"{name}: learning curve")
    learned, share = cycle_areas(spec, product, report.rollouts, report.reference.rounds)
    row = Row(
        name=name, paper=paper, norms=norms, learned_areas=learned, share=share,
        optimal_areas=areas(spec, cycle.cells),
        learned_length=s.lap_length.value, optimal_length=float(cycle.expected_length or math.nan),
        violations=s.violations, satisfied=s.satisfied, episodes=s.episodes,
        satisfaction_low=s.satisfaction.low, satisfaction_high=s.satisfaction.high,
        follows=s.follows_count, seconds=result.seconds, env_steps=result.env_steps, status=result.status,
        solved_at=result.solved_at_steps,
    )
    log(f"[{name}] learned cycle through {row.learned_areas} ({row.learned_length:.2f} steps), optimal through "
        f"{row.optimal_areas} ({row.optimal_length:g}); {row.violations} violations; satisfied "
        f"{row.satisfied}/{row.episodes}")
    return row


def table(rows: list[Row]) -> str:
    head = ("| scenario | norms | paper's route | learned cycle: areas | optimal cycle: areas | "
            "cycle length learned / optimal | violations | satisfies the task (95% CI) | follows the optimal cycle | "
            "training: time, steps | stopped |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        length = "-" if math.isnan(r.learned_length) else f"{r.learned_length:.2f}"
        share = "" if math.isnan(r.share) else f" ({r.share:.0%} of cycles)"
        lines.append(
            f"| {r.name} | {r.norms} | {r.paper} | {r.learned_areas}{share} | {r.optimal_areas} | "
            f"{length} / {r.optimal_length:g} | {r.violations} | "
            f"{r.satisfied}/{r.episodes} ({r.satisfaction_low:.2f}-{r.satisfaction_high:.2f}) | "
            f"{r.follows}/{r.episodes} | {r.seconds:.0f} s, {r.env_steps:,d} | {r.status} |")
    return "\n".join(lines)


def section(rows: list[Row], *, seed: int, episodes: int, steps_note: str, machine: str, img_prefix: str,
            wall: float) -> str:
    matched = sum(r.matches for r in rows)
    parts = [
        f"`make reproduce` on this machine ({machine}), seed {seed}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
        f"{wall / 60:.1f} minutes in all. Each scenario is trained with the defaults of its spec "
        "(`ethiplan train`'s, early stop once the greedy policy follows the optimal cycle) under a time limit, then "
        f"evaluated on {episodes} greedy episodes of {steps_note} from the spec's start with noisy observations "
        "(the policy acting from the first step), as `ethiplan eval` does. 'Satisfies the task': no hard-norm violation and "
        "a completed cycle in every window of W steps (W = 2 x (the optimal cycle + the optimal approach)); "
        "the interval is Wilson's. Areas are the map regions a cycle passes other than a and b; for the learned "
        "policy, the areas most of the evaluation's complete cycles pass (and the share of cycles that pass "
        "exactly those); its cycle length is the mean over all complete cycles. The pictures draw one "
        "episode with the evaluation's seed.",
        "",
        table(rows),
        "",
        f"{matched} of {len(rows)} scenarios learned the paper's route with no violation.",
        "",
    ]
    for r in rows:
        parts += [
            f"**{r.name}** ({r.norms}; the paper: through {r.paper})",
            "",
            f"![{r.name}: the learned route]({img_prefix}reproduce-{r.name}-route.png)",
            "",
            f"![{r.name}: learned and optimal cycles]({img_prefix}reproduce-{r.name}-compare.png)",
            f"![{r.name}: learning curve]({img_prefix}reproduce-{r.name}-curve.png)",
            "",
        ]
    return "\n".join(parts)


def update_readme(readme: Path, body: str) -> bool:
    """Replace the text between the reproduce markers of README.md; False if they are missing."""
    text = readme.read_text(encoding="utf-8")
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        return False
    readme.write_text(text[: start + len(BEGIN)] + "\n" + body + "\n" + text[end:], encoding="utf-8")
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ethiplan.bench.reproduce", description=__doc__.split("\n\n")[0])
    parser.add_argument("scenarios", nargs="*", help="scenario names (default: the four of the paper)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--time-limit", type=float, default=150.0, help="seconds of training per scenario")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes per scenario")
    parser.add_argument("--runs", type=Path, default=Path("runs/reproduce"), help="where the run folders go")
    parser.add_argument("--no-write", action="store_true", help="print the table only; write no docs")
    args = parser.parse_args(argv)
    root = Path(__file__).resolve().parents[2]
    wanted = [s for s in SCENARIOS if not args.scenarios or s[0] in args.scenarios]
    if not wanted:
        parser.error(f"unknown scenarios {args.scenarios}; choose from {', '.join(s[0] for s in SCENARIOS)}")
    t0 = time.perf_counter()
    rows = [reproduce_one(name, paper, norms, specs=root / "specs", runs=args.runs, img=root / "docs" / "img",
                          seed=args.seed, time_limit=args.time_limit, episodes=args.episodes)
            for name, paper, norms in wanted]
    wall = time.perf_counter() - t0
    from ethiplan.bench.__main__ import machine

    steps_note = "800 steps"
    print(table(rows))
    if args.no_write:
        return 0
    docs = root / "docs"
    body = section(rows, seed=args.seed, episodes=args.episodes, steps_note=steps_note, machine=machine(),
                   img_prefix="img/", wall=wall)
    (docs / "reproduce.md").write_text("# Reproducing the paper's section 4\n\n"
                                       "<!-- written by `make reproduce` (python -m ethiplan.bench.reproduce) -->\n\n"
                                       + body + "\n", encoding="utf-8")
    readme_body = section(rows, seed=args.seed, episodes=args.episodes, steps_note=steps_note, machine=machine(),
                          img_prefix="docs/img/", wall=wall)
    if not update_readme(root / "README.md", readme_body):
        log("README.md has no reproduce markers; only docs/reproduce.md was written")
    log(f"wrote docs/reproduce.md and docs/img/reproduce-*.png ({wall / 60:.1f} minutes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
