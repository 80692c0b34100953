"""``ethiplan train SPEC``: deep recurrent Q-learning on the spec's product POMDP (Algorithm 1).

A thin layer over :func:`ethiplan.agent.train.train`: resolve the options,
set up or reopen the run folder, show progress (rich on a terminal, plain log
lines otherwise), turn Ctrl-C into a clean stop, and print the learned route.
torch is imported inside the function body only, so ``ethiplan --help`` stays fast.
"""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Annotated, Optional

import typer

from ethiplan.commands.common import fail, stderr, stdout
from ethiplan.errors import EthiplanError


def _default_out(spec_path: Path) -> Path:
    base = Path("runs") / spec_path.stem
    out, n = base, 1
    while (out / "checkpoint.pt").exists():
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


def train(
    spec: Annotated[
        Optional[Path], typer.Argument(help="The spec file (.eth) to train on (optional with --resume).",
                                       show_default=False, metavar="SPEC")
    ] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Run folder (default: runs/<spec name>).")] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help="Seed of every random generator of the run.")] = None,
    episodes: Annotated[Optional[int], typer.Option("--episodes", help="Training episodes E (cap).")] = None,
    steps: Annotated[Optional[int], typer.Option("--steps", help="Steps per episode N.")] = None,
    envs: Annotated[Optional[int], typer.Option("--envs", help="Parallel environment copies.")] = None,
    max_env_steps: Annotated[
        Optional[int], typer.Option("--max-env-steps", help="Environment-step budget (0: episodes x steps).")
    ] = None,
    time_limit: Annotated[
        Optional[float], typer.Option("--time-limit", help="Stop after this many seconds of training.")
    ] = None,
    config: Annotated[
        Optional[Path], typer.Option("--config", help="A YAML file of training options (any option).")
    ] = None,
    resume: Annotated[
        Optional[Path], typer.Option("--resume", help="Continue the run in this folder from its checkpoint.")
    ] = None,
    automaton_aware: Annotated[
        Optional[bool], typer.Option("--automaton-aware/--task-unaware",
                                     help="Feed the automaton state to the network (default: unaware, as the paper).")
    ] = None,
    device: Annotated[Optional[str], typer.Option("--device", help="auto, cpu or cuda.")] = None,
    no_early_stop: Annotated[
        bool, typer.Option("--no-early-stop", help="Train for the whole budget, even once the policy is optimal.")
    ] = False,
    plain: Annotated[bool, typer.Option("--plain", help="Plain log lines instead of the live display.")] = False,
    shield: Annotated[
        bool, typer.Option("--shield", help="Safe learning: only actions that keep the hard norms for sure, "
                                            "given the belief support (docs/shield.md).")
    ] = False,
) -> None:
    """Learn a policy that completes the task, never breaks a hard norm and weighs the soft ones."""
    from ethiplan.commands.extras import require

    require("ethiplan train", "train", "torch", "gymnasium")
    try:
        _train(spec, out, seed, episodes, steps, envs, max_env_steps, time_limit, config, resume,
               automaton_aware, device, no_early_stop, plain, shield)
    except EthiplanError as err:
        fail(err)


def _train(spec_path, out, seed, episodes, steps, envs, max_env_steps, time_limit, config_path, resume,
           automaton_aware, device, no_early_stop, plain, shield=False) -> None:
    import torch

    import ethiplan
    from ethiplan.agent import config as configmod
    from ethiplan.agent.checkpoint import RunFolder
    from ethiplan.agent.train import Trainer
    from ethiplan.agent.train import train as run_training
    from ethiplan.product.product import build_product, translate_spec
    from ethiplan.errors import RunFolderError
    from ethiplan.eval.judge import optimal_reference
    from ethiplan.spec import load_spec, parse_spec

    overrides = {
        "seed": seed, "episodes": episodes, "steps": steps, "num_envs": envs, "max_env_steps": max_env_steps,
        "time_limit": time_limit, "automaton_aware": automaton_aware, "device": device,
        "early_stop": False if no_early_stop else None,
        "shield": True if shield else None,
    }
    yaml_options = configmod.load_yaml(config_path) if config_path is not None else {}
    if resume is not None:
        folder = RunFolder(resume)
        source = folder.read_spec_source()
        spec = parse_spec(source, str(resume / "spec.eth"))
        if spec_path is not None and Path(spec_path).read_text(encoding="utf-8") != source:
            raise RunFolderError(f"{resume}: the run was trained on another spec than {spec_path}")
        saved = folder.read_config()
        saved = {k: v for k, v in saved.items() if k in configmod.FIELDS}
        cfg = configmod.resolve(None, {k: configmod.check_value(k, v, str(resume / "config.yaml"))
                                       for k, v in saved.items()} | yaml_options, overrides)
    else:
        if spec_path is None:
            raise RunFolderError("give a SPEC to train on, or --resume DIR to continue a run")
        spec = load_spec(spec_path)
        cfg = configmod.resolve(spec.training, yaml_options, overrides)
        folder = RunFolder(out if out is not None else _default_out(Path(spec_path)))

    ldgba = translate_spec(spec)
    product = build_product(spec, ldgba)
    reference = optimal_reference(spec, ldgba)
    the_shield = None
    if cfg.shield:  # built once per spec, cached in the run folder (shield.npz)
        import time

        from ethiplan.shield import default_start_sets, load_or_build

        t0 = time.perf_counter()
        the_shield, reused = load_or_build(product, default_start_sets(product, cfg.random_start),
                                           folder.path if resume is not None else None)
        shield_note = (f"shield: {the_shield.num_supports:,d} belief supports, "
                       f"{'reused' if reused else f'built in {time.perf_counter() - t0:.2f} s'} "
                       f"({folder.path / 'shield.npz'})")
    trainer = Trainer(spec, cfg, product=product, reference=reference, shield=the_shield)
    if resume is not None:
        state = folder.load_checkpoint()
        try:
            trainer.load_state_dict(state)
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise RunFolderError(f"{resume}/checkpoint.pt: does not match this run ({type(exc).__name__}: "
                                 f"{str(exc).splitlines()[0][:200]})") from None
        folder.truncate_metrics(trainer.episodes, trainer.env_steps)
    else:
        extra = {"ethiplan_version": ethiplan.__version__, "torch_version": str(torch.__version__),
                 "spec": str(spec_path)}
        folder.create(spec.source, configmod.to_yaml(cfg, extra))
        if spec.automaton is not None:  # the run folder's spec.eth must find its HOA file
            from ethiplan.automata.imported import copy_automaton

            copy_automaton(spec, folder.path)
        if the_shield is not None:
            from ethiplan.shield import save_shield

            save_shield(the_shield, folder.path / "shield.npz")

    from ethiplan.agent.tensorboard import LoggingFolder, open_writer

    writer, note = open_writer(folder.path, trainer.env_steps + 1 if resume is not None else None)
    if writer is None:
        stderr.print(note, markup=False, highlight=False, soft_wrap=True)
    else:
        folder = LoggingFolder(folder, writer, trainer, configmod.to_yaml(cfg))
    live = not plain and stdout.is_terminal
    display = _Display(cfg, live)
    stop = {"requested": False}

    def on_sigint(signum, frame):
        if stop["requested"]:
            raise KeyboardInterrupt
        stop["requested"] = True

    previous = signal.signal(signal.SIGINT, on_sigint)
    if the_shield is not None:
        stdout.print(shield_note, markup=False, highlight=False, soft_wrap=True)
    stdout.print(f"training {spec.name!r} -> {folder.path}  (optimal cycle: {reference.length} steps through "
                 f"{', '.join(sorted(reference.regions)) or 'no region'}; Ctrl-C stops and keeps the checkpoint)",
                 markup=False, highlight=False, soft_wrap=True)
    try:
        with display:
            result = run_training(spec, cfg, trainer=trainer, callback=display.update,
                                  stop=lambda: stop["requested"], folder=folder)
    finally:
        signal.signal(signal.SIGINT, previous)
        folder.close()
    _report(result, trainer, folder, spec, product, cfg)


def _fmt(x, spec="{:.2f}") -> str:
    import math

    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else spec.format(x)


def _line(p) -> str:
    ev = p.evaluation
    evs = (f"  eval: follows {ev['success_rate']:.0%} satisfies {ev['satisfaction_rate']:.0%} "
           f"violations {ev['violations']}") if ev else ""
    return (f"steps {p.env_steps:>8,d}/{p.budget_steps:,d}  episodes {p.episodes:>5d}  {p.steps_per_s:>6.0f} steps/s  "
            f"eps {p.epsilon:.3f}  return10 {_fmt(p.return_10)}  return50 {_fmt(p.return_50)}  "
            f"loss {_fmt(p.loss, '{:.4f}')}{evs}")


class _Display:
    """The progress display: a rich live panel on a terminal, log lines otherwise."""

    def __init__(self, cfg, live: bool) -> None:
        self.cfg, self.live, self._live = cfg, live, None

    def __enter__(self):
        if self.live:
            from rich.live import Live

            self._live = Live(self._render(None), console=stdout, refresh_per_second=4, transient=False)
            self._live.__enter__()
        return self

    def __exit__(self, *exc):
        if self._live is not None:
            self._live.__exit__(*exc)
        return False

    def _render(self, p):
        from rich.table import Table

        table = Table(show_header=False, box=None, pad_edge=False)
        table.add_column(style="bold")
        table.add_column()
        if p is None:
            table.add_row("status", "starting")
            return table
        ev = p.evaluation or {}
        table.add_row("steps", f"{p.env_steps:,d} / {p.budget_steps:,d}   ({p.steps_per_s:,.0f} steps/s, "
                               f"{p.seconds:.0f} s)")
        table.add_row("episodes", f"{p.episodes:,d}   updates {p.updates:,d}")
        table.add_row("epsilon", f"{p.epsilon:.3f}")
        table.add_row("return", f"last 10: {_fmt(p.return_10)}   last 50: {_fmt(p.return_50)}   "
                                f"loss {_fmt(p.loss, '{:.4f}')}")
        if ev:
            table.add_row("greedy eval", f"follows the optimal cycle {ev['success_rate']:.0%}   "
                                         f"satisfies {ev['satisfaction_rate']:.0%}   violations {ev['violations']}   "
                                         f"cycle {_fmt(ev['mean_cycle_length'], '{:.1f}')}/{ev['optimal_cycle_length']}")
        return table

    def update(self, p) -> None:
        if self._live is not None:
            self._live.update(self._render(p))
        elif p.event in ("log", "eval"):
            stdout.print(_line(p), markup=False, highlight=False, soft_wrap=True)


def _report(result, trainer, folder, spec, product, cfg) -> None:
    from ethiplan.eval.judge import path_records

    solved = (f"; the greedy policy first followed the optimal cycle after {result.solved_at_steps:,d} steps "
              f"({result.solved_at_seconds:.1f} s)") if result.solved_at_steps is not None else ""
    stdout.print(f"stopped ({result.status}) after {result.env_steps:,d} steps, {result.episodes:,d} episodes, "
                 f"{result.seconds:.1f} s{solved}", markup=False, highlight=False, soft_wrap=True)
    if result.status == "interrupted":
        stderr.print(f"interrupted: the checkpoint is in {folder.path}; continue with "
                     f"`ethiplan train --resume {folder.path}`", markup=False, highlight=False, soft_wrap=True)
    if trainer.best_state is not None:
        trainer.net.load_state_dict(trainer.best_state)
    ev = trainer.evaluate(seed=int(cfg.seed) + 12345)
    s = ev.summary()
    stdout.print(f"best policy, {cfg.eval_episodes} greedy episodes from the start: follows the optimal cycle "
                 f"{s['success_rate']:.0%}, satisfies the task {s['satisfaction_rate']:.0%}, "
                 f"violations {s['violations']}, mean cycle {_fmt(s['mean_cycle_length'], '{:.1f}')} steps "
                 f"(optimal {s['optimal_cycle_length']})", markup=False, highlight=False, soft_wrap=True)
    path = [tuple(r["cell"]) for r in path_records(product, ev.rollouts, 0)]
    ends = [t for t in range(len(path) - 1) if ev.rollouts.round[t, 0]]
    if len(ends) >= 2:
        # the last complete cycle of episode 1: from one accepting visit to the next
        cycle = path[ends[-2] + 1: ends[-1] + 2]
        regions = sorted({spec.grid.symbol(c) for c in cycle} - {"."})
        stdout.print(f"learned cycle (episode 1): {len(cycle) - 1} steps through {', '.join(regions)} "
                     f"(optimal: {trainer.reference.length} through {', '.join(sorted(trainer.reference.regions))})",
                     markup=False, highlight=False, soft_wrap=True)
        shown, legend = cycle, "learned cycle"
    else:
        shown, legend = path, "learned path (no complete cycle)"
    stdout.print(f"{legend}: " + " ".join(f"{r},{c}" for r, c in shown), markup=False, highlight=False,
                 soft_wrap=True)
    from ethiplan.viz.text import draw_map, path_overlay

    typer.echo(draw_map(spec, [path_overlay(shown, legend=legend)]).plain(), nl=False)
    stdout.print(f"run folder: {folder.path}", markup=False, highlight=False)
