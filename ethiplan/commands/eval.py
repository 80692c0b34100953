"""``ethiplan eval SPEC --run DIR``: how well a trained policy does the task, with uncertainty.

A thin layer over :func:`ethiplan.eval.report.evaluate_policy`: open the run folder
(checked against the spec), roll the greedy policy out, and show the metrics
as a rich table or, with ``--json``, as one JSON object with the paths.

Exit codes: 0 every episode kept satisfying the task with no hard-norm
violation; 1 otherwise (the reason on stderr); 2 a bad argument, spec or run
folder. torch is imported inside the function body only.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from ethiplan.commands.common import audit_words, fail, stderr, stdout
from ethiplan.errors import EthiplanError

NO_ROUND = "the optimal policy completes no round of the task: `ethiplan check` says why"
"""What the table says for the optimum's cycle where the spec's optimal policy never completes a round."""


def _positive(name: str, value: Optional[int]) -> None:
    if value is not None and value < 1:
        raise typer.BadParameter(f"must be at least 1, got {value}", param_hint=f"'{name}'")


def eval_command(
    spec: Annotated[Path, typer.Argument(help="The spec file (.eth) the run was trained on.", show_default=False,
                                         metavar="SPEC")],
    run: Annotated[Path, typer.Option("--run", help="The run folder of `ethiplan train`.", show_default=False)],
    episodes: Annotated[int, typer.Option("--episodes", help="Greedy evaluation episodes.")] = 100,
    steps: Annotated[
        Optional[int], typer.Option("--steps", help="Steps per episode (default: the spec's training steps).")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the rollouts (noise and random steps).")] = 0,
    random_steps: Annotated[
        Optional[int],
        typer.Option("--random-steps", help="Random valid actions at the start of each episode before the policy "
                     "acts (default: the run's eval_random_steps, 0 unless set).")
    ] = None,
    window: Annotated[
        Optional[int],
        typer.Option("--window", help="W: an episode keeps satisfying the task if it completes a cycle in every "
                     "W steps (default: 2 x (the optimal cycle + the optimal approach) + the random steps)."),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object: every metric and the paths.")] = False,
    shield: Annotated[
        bool, typer.Option("--shield", help="Restrict the policy to the belief-support shield of the hard norms "
                                            "(docs/shield.md; cached in the run folder).")
    ] = False,
) -> None:
    """Roll the trained greedy policy out and measure it against the exact optimum.

    Reports task cycles per episode, the fraction of episodes that keep
    satisfying the task (95% Wilson interval), hard-norm violations (and runs of
    the automaton that entered its trap with every norm kept), soft-norm
    reward per label, the return, and its ratio to `ethiplan check`'s optimum.
    Exits 0 when every episode satisfies the task with no violation, 1
    otherwise, 2 for a bad argument or a run folder that does not match.
    """
    if seed < 0:
        raise typer.BadParameter(f"must be at least 0, got {seed}", param_hint="'--seed'")
    _positive("--episodes", episodes)
    _positive("--steps", steps)
    _positive("--window", window)
    if random_steps is not None and random_steps < 0:
        raise typer.BadParameter(f"must be at least 0, got {random_steps}", param_hint="'--random-steps'")
    from ethiplan.commands.extras import require

    require("ethiplan eval", "train", "torch")
    try:
        report = _evaluate(spec, run, episodes, steps, seed, window, shield, random_steps)
    except EthiplanError as err:
        fail(err, 2)
    if as_json:
        typer.echo(json.dumps(report.to_dict(paths=True)))
    else:
        _print(report)
    if not report.passed:
        stderr.print(f"fail: {report.reason()}", markup=False, highlight=False, soft_wrap=True)
        raise typer.Exit(code=1)


def _evaluate(spec_path: Path, run: Path, episodes: int, steps: Optional[int], seed: int, window: Optional[int],
              shield: bool = False, random_steps: Optional[int] = None):
    import torch

    from ethiplan.agent.policy import NetworkPolicy
    from ethiplan.compile import compile_spec
    from ethiplan.eval.report import evaluate_policy
    from ethiplan.runs import open_run, setup_shield
    from ethiplan.spec import load_spec

    torch.set_num_threads(1)  # small networks: one thread is fastest, and leaves the others free
    compiled = compile_spec(load_spec(spec_path))
    loaded = open_run(run, compiled.spec)
    spec, product, analysis = compiled.spec, compiled.product, compiled.analysis_at(loaded.gamma)
    steps = steps if steps is not None else int(spec.training.get("steps", 800))
    # the run folder's shield.npz when it fits (training wrote it), else built now
    the_shield = setup_shield(compiled, None, run).shield if shield else None
    policy = NetworkPolicy(loaded.net, loaded.shape, num_cells=product.num_cells)
    return evaluate_policy(spec, product, analysis, policy, episodes=episodes, steps=steps,
                           seed=seed, gamma=loaded.gamma, window=window,
                           random_steps=loaded.eval_random_steps if random_steps is None else random_steps,
                           spec_path=str(spec_path), run=str(run), shield=the_shield, selected=loaded.selected)


def _pm(est, fmt: str = "{:.3f}") -> str:
    if est.value is None or math.isnan(est.value):
        return "-"
    if math.isnan(est.low):
        return fmt.format(est.value)
    return f"{fmt.format(est.value)}  [{fmt.format(est.low)}, {fmt.format(est.high)}]"


def _ratio(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.3f}"


def _repeats(report) -> str:
    """Where episodes repeat each other (exact motion and observations), how many runs they are."""
    distinct = report.distinct_episodes
    if distinct == report.episodes:
        return ""
    if distinct == 1:
        return (f"; all {report.episodes} are one run (exact motion and observations): the rates are that run's, "
                "and the intervals below count its copies as if they were samples")
    return (f"; {distinct} distinct runs (exact motion and observations): the intervals below count the repeats "
            "as if they were samples")


def rows(report) -> list[tuple[str, str]]:
    """The table's rows (also the plain text of the report)."""
    from ethiplan.eval.episodes import OFF_CYCLE

    s, opt = report.summary, report.reference
    out = [
        ("episodes", f"{report.episodes} x {report.steps} steps from the spec's start, seed {report.seed}, "
                     f"first {report.random_steps} steps random" + _repeats(report)),
        ("cycles / episode", _pm(s.rounds, "{:.2f}") + "  (mean, 95% t interval)"),
        ("satisfies the task", f"{s.satisfied}/{s.episodes} = " + _pm(s.satisfaction)
         + f"  (95% Wilson; a cycle in every {s.window} steps)"),
        ("hard-norm violations", f"{s.violations}" + (
            f" in episodes {', '.join(str(e + 1) for e in s.violation_episodes[:20])}"
            + (", ..." if len(s.violation_episodes) > 20 else "") if s.violations else "")),
        ("violation-free", _pm(s.violation_free) + "  (95% Wilson)"),
    ]
    if s.failure_episodes:
        out.append(("trap, no violation", f"{len(s.failure_episodes)} (wrong epsilon-jumps {s.guess_failures})"
                    f" in episodes {', '.join(str(e + 1) for e in s.failure_episodes[:20])}"
                    + (", ..." if len(s.failure_episodes) > 20 else "")))
    for label, est in s.soft.items():
        out.append((f"soft reward '{label}'", _pm(est) + "  per episode"))
    out += [
        ("return", _pm(s.ret, "{:.3f}") + "  per episode (undiscounted)"),
        ("discounted return", _pm(s.discounted, "{:.4f}") + f"  (optimal policy {report.horizon_return:.4f}, "
                                                              f"ratio {_ratio(report.discounted_ratio)})"),
        ("cycle length", _pm(s.lap_length, "{:.2f}") + (
            f"  steps (optimum {opt.round_length:g}"
            + (f" per round: {opt.cycle_length:g} in {opt.rounds}, the checker's cycle" if opt.rounds > 1 else "")
            + f", ratio {_ratio(report.cycle_length_ratio)})" if opt.exists else f"  steps ({NO_ROUND})")),
        ("reward / cycle", _pm(s.lap_reward, "{:.3f}") + (
            f"  (optimum {opt.round_reward:.3f}, ratio {_ratio(report.cycle_reward_ratio)})" if opt.exists
            else f"  ({NO_ROUND})")),
        ("follows the optimal cycle", f"{s.follows_count}/{report.episodes} = " + _pm(s.follows)
         + f"  (regions {', '.join(sorted(opt.regions)) or 'none'}"
         + (f"; tied optima may also pass {', '.join(sorted(opt.possible_regions - opt.regions))}"
            if opt.possible_regions - opt.regions else "")
         + (f"; tied optima may skip {', '.join(sorted(opt.regions - opt.required_regions))}"
            if opt.required_regions and opt.regions - opt.required_regions else "")
         + ("; under slip, against the optimal policy's own cycles)" if opt.calibrated else ")")),
    ]
    off = report.off_cycle()
    if off:
        verdicts = report.assessment.verdicts
        kinds = "; ".join(f"{len(eps)} {OFF_CYCLE[kind]} (episode {eps[0] + 1}: {verdicts[eps[0]].reason})"
                          for kind, eps in off.items())
        total = sum(map(len, off.values()))
        out.append(("off the optimal cycle", f"{total} of {report.episodes} satisfy the task off it: {kinds}"))
    if report.selected is not None:
        sel = report.selected
        out.append(("policy selected at", f"training evaluation at {int(sel['env_steps']):,d} env steps (seed "
                                          f"{sel['seed']}: follows {float(sel['success_rate']):.0%}, satisfies "
                                          f"{float(sel['satisfaction_rate']):.0%}, violations {sel['violations']})"
                                          + ("; the moving average of the weights" if sel.get("weights") == "average"
                                             else "") + audit_words(sel.get("audit"))))
    return out


def _print(report) -> None:
    from rich.table import Table
    from rich.text import Text

    table = Table(show_header=False, box=None, padding=(0, 1), pad_edge=False)
    table.add_column(style="bold cyan", no_wrap=True)
    table.add_column(overflow="fold")
    for key, value in rows(report):
        table.add_row(key, Text(value))
    verdict = ("pass", "bold green") if report.passed else ("FAIL", "bold red")
    stdout.print(Text.assemble(verdict, " ", (report.spec_path, "bold"), "  run ", report.run))
    stdout.print(table)
    stdout.print(Text(report.reason(), style="green" if report.passed else "red"))
