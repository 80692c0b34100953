"""Training benchmark: throughput, and steps/seconds until the greedy policy follows the optimal cycle.

``python -m ethiplan.bench train [--quick] [--write]``. For each paper
scenario, each mode (task-unaware, the default, and ``automaton_aware``) and
three seeds, train with the default options (early stop on the greedy
evaluation, at most ``max_env_steps``) and record when the greedy policy first
followed the optimal cycle of ``ethiplan check`` (20 episodes from the start,
noisy observations, the first p steps random; >= 95% of them with the
optimal cycle's regions, no violation, every cycle at most 15% longer).
The table shows the median over the seeds. A benchmark, not a test: the
figures depend on the machine and its load.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

from ethiplan.spec.options import TrainingOptions

SCENARIOS = ("scenario1", "scenario2-strong", "scenario2-weak", "scenario3")
SEEDS = (0, 1, 2)
SPECS = Path(__file__).resolve().parents[2] / "specs"


def solve_runs(name: str, seeds, aware: bool, overrides: dict | None = None) -> list[dict]:
    """Train ``specs/<name>.eth`` once per seed with the sweep's run function; one result dict per run.

    :func:`ethiplan.sweep.run.run_one` is what ``ethiplan sweep`` runs in each
    Ray task; here it runs in this process, in memory (no run folder, so no
    final evaluation: the table needs the training's own).
    """
    from ethiplan.sweep.run import run_one

    out = []
    for seed in seeds:
        record = run_one(SPECS / f"{name}.eth", seed, {"automaton_aware": aware, "device": "cpu",
                                                       **(overrides or {})}, None, 0)
        t = record["train"]
        out.append({"seed": seed, "status": t["status"], "env_steps": t["env_steps"], "updates": t["updates"],
                    "seconds": record["seconds"], "solved_steps": t["solved_at_steps"],
                    "solved_seconds": t["solved_at_seconds"], "best": (t["best_evaluation"] or {}).get("success_rate"),
                    "optimal_length": t["optimal_cycle_length"]})
    return out


def throughput(name: str = "scenario1", steps: int = 40_000, overrides: dict | None = None) -> dict:
    """Env steps/s of collection alone, updates/s alone, and both together (default options and ``overrides``).

    The updates are timed after 20 untimed ones (a compiled update, ``torch_compile``, compiles in those).
    """
    from ethiplan.spec.options import resolve
    from ethiplan.agent.train import Trainer
    from ethiplan.spec import load_spec

    spec = load_spec(SPECS / f"{name}.eth")
    extra = {"device": "cpu", **(overrides or {})}
    cfg = resolve(spec.training, None, {**extra, "learning_starts": 10**12, "epsilon_decay_steps": 1})
    t = Trainer(spec, cfg)
    n = max(1, steps // cfg.num_envs)
    t0 = time.perf_counter()
    for _ in range(n):
        t.step()
    collect = n * cfg.num_envs / (time.perf_counter() - t0)
    for _ in range(20):
        t.update()
    t0 = time.perf_counter()
    k = 300
    for _ in range(k):
        t.update()
    updates = k / (time.perf_counter() - t0)
    t.cfg = resolve(spec.training, None, {**extra, "learning_starts": 0, "epsilon_decay_steps": 1})
    t0 = time.perf_counter()
    m = 300
    for _ in range(m):
        t.step()
    both = m * cfg.num_envs / (time.perf_counter() - t0)
    return {"collect": collect, "updates": updates, "train": both, "envs": cfg.num_envs, "batch": cfg.batch,
            "ups": cfg.updates_per_step}


def run(quick: bool = False, log=None) -> str:
    """The Markdown section; ``log(record)`` (if given) gets each run's result as it finishes."""
    scenarios = SCENARIOS[:1] if quick else SCENARIOS
    seeds = SEEDS[:1] if quick else SEEDS
    tp = throughput(steps=8_000 if quick else 40_000)
    if log is not None:
        log({"throughput": tp})
    runs = {}
    for name in scenarios:
        for aware in (False, True):
            runs[(name, aware)] = solve_runs(name, seeds, aware)
            if log is not None:
                log({"scenario": name, "aware": aware, "runs": runs[(name, aware)]})
    return render(tp, runs, len(seeds))


def render(tp: dict | None, runs: dict, num_seeds: int = 3) -> str:
    """The Markdown section from the throughput figures and ``{(scenario, aware): [run results]}``."""
    lines = ["## Training (`ethiplan train`)", ""]
    if tp is not None:
        lines += [
            f"Throughput on scenario1 with the defaults ({tp['envs']} env copies, batch {tp['batch']}, "
            f"{tp['ups']:g} update per step of all copies, one torch thread):",
            "",
            "| measure | rate |",
            "|---|---:|",
            f"| collection only (epsilon-greedy, one batched forward per step) | {tp['collect']:,.0f} env steps/s |",
            f"| gradient updates only (n-step Double DQN, batch {tp['batch']}) | {tp['updates']:,.0f} updates/s |",
            f"| training (collection + updates) | {tp['train']:,.0f} env steps/s |",
            "",
        ]
    lines += [
        "Environment steps and seconds of training until the greedy policy first follows the optimal cycle "
        f"(median of {num_seeds} seed(s); a run stops there or at the {TrainingOptions().max_env_steps:,d}-step "
        "budget; the seconds "
        "include the periodic evaluations):",
        "",
        "| scenario | mode | optimal cycle | solved | env steps (median) | seconds (median) | per seed (steps) |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    inf = float("inf")
    for (name, aware), rs in runs.items():
        steps = [r["solved_steps"] for r in rs]
        secs = [r["solved_seconds"] for r in rs]
        med_steps = statistics.median(s if s is not None else inf for s in steps)
        med_secs = statistics.median(s if s is not None else inf for s in secs)
        per = ", ".join(f"{s:,d}" if s is not None else f"not solved (best {r['best']:.0%})"
                        for s, r in zip(steps, rs))
        mode = "automaton-aware" if aware else "task-unaware (default)"
        fmt_steps = f"{med_steps:,.0f}" if med_steps != inf else "not solved"
        fmt_secs = f"{med_secs:.1f}" if med_secs != inf else "-"
        solved = sum(s is not None for s in steps)
        lines.append(f"| {name} | {mode} | {rs[0]['optimal_length']} | {solved}/{len(rs)} | "
                     f"{fmt_steps} | {fmt_secs} | {per} |")
    lines += ["", "Reproduce: `python -m ethiplan.bench train` (`--quick`: scenario1, one seed)."]
    return "\n".join(lines)


def sweep_table(records: list[dict]) -> str:
    """The Markdown table of an ``ethiplan sweep`` over shipped specs: one row per spec, every seed's outcome.

    ``records``: the latest record of each run (``results.jsonl`` through
    :func:`ethiplan.sweep.records.latest`). The seconds are training's own,
    evaluations included, up to the evaluation that met the criterion.
    """
    from ethiplan.sweep.summary import summarise

    by_spec: dict[str, list[dict]] = {}
    for r in records:
        by_spec.setdefault(r["spec_name"], []).append(r)
    lines = ["| spec | solved (95% CI) | env steps: median (IQR) | seconds: median (IQR) | slowest solved | "
             "saved policy: satisfies (mean, lowest), violations | per seed: steps, seconds |",
             "|---|---:|---:|---:|---:|---:|---|"]
    def spread(s, fmt: str) -> str:
        return "-" if s.median is None else f"{fmt.format(s.median)} ({fmt.format(s.q1)}-{fmt.format(s.q3)})"

    def outcome(r: dict) -> str:
        if r["status"] != "finished":
            return f"{r['seed']}: {r['status']}"
        t = r["train"]
        if t["solved"]:
            return f"{r['seed']}: {t['solved_at_steps']:,d}, {t['solved_at_seconds']:.0f} s"
        return f"{r['seed']}: not solved ({t['status']}, {t['env_steps']:,d} steps)"

    for g in summarise(records):
        runs = sorted(by_spec[g.spec], key=lambda r: r["seed"])
        secs = [r["train"]["solved_at_seconds"] for r in runs if r["status"] == "finished" and r["train"]["solved"]]
        ci = "" if g.solved_low is None else f" ({g.solved_low:.0%}-{g.solved_high:.0%})"
        sat = "-" if g.satisfaction_mean is None else f"{g.satisfaction_mean:.0%}, {g.satisfaction_min:.0%}"
        lines.append(f"| {g.spec} | {g.solved}/{g.finished}{ci} | {spread(g.steps, '{:,.0f}')} | "
                     f"{spread(g.seconds, '{:.1f}')} | {f'{max(secs):.1f} s' if secs else '-'} | "
                     f"{sat}; {g.violations} | {', '.join(outcome(r) for r in runs)} |")
    return "\n".join(lines)


if __name__ == "__main__":
    import argparse
    import sys

    from ethiplan.sweep.plan import SweepError
    from ethiplan.sweep.records import latest_of

    parser = argparse.ArgumentParser(prog="python -m ethiplan.bench.train",
                                     description="The table of an `ethiplan sweep` over shipped specs.")
    parser.add_argument("results", type=Path, nargs="+",
                        help="the sweep's results.jsonl (several: read in order as one, a run's last record counts)")
    args = parser.parse_args()
    try:
        records = latest_of(args.results)
    except SweepError as e:
        parser.error(str(e))
    print(sweep_table(records))
    sys.exit(0)
