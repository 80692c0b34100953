"""``ethiplan train SPEC``: deep recurrent Q-learning on the spec's product POMDP (Algorithm 1).

A thin layer over the library: resolve the options
(:func:`ethiplan.spec.options.resolve`), compile the spec
(:func:`ethiplan.compile.compile_spec`), create or resume the run folder and
set up the shield (:mod:`ethiplan.runs`), train
(:func:`ethiplan.agent.train.train`), and show progress (rich on a terminal,
plain log lines otherwise); Ctrl-C becomes a clean stop.

The training flags are not declared here: every option of
:class:`~ethiplan.spec.options.TrainingOptions` with a ``flag`` becomes one
(:func:`option_parameters`), its help text taken from the table. torch is
imported inside the function body only, so ``ethiplan --help`` stays fast.
"""

from __future__ import annotations

import functools
import inspect
import signal
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from ethiplan.commands.common import audit_words, fail, stderr, stdout
from ethiplan.errors import EthiplanError
from ethiplan.spec.options import FIELDS, type_name

_PYTHON_TYPES = {"int": int, "float": float, "str": str, "bool": bool}


def _default_out(spec_path: Path) -> Path:
    base = Path("runs") / spec_path.stem
    out, n = base, 1
    while out.exists() and (not out.is_dir() or any(out.iterdir())):  # the first free runs/<name>-N
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


def _flag_help(name: str) -> str:
    f = FIELDS[name]
    if f.metadata["flag_help"]:
        return f.metadata["flag_help"]
    doc, default = f.metadata["doc"], f.default
    text = f"{doc[0].upper()}{doc[1:]}"
    if f.metadata["flag_value"] is not None:  # a switch: off unless given
        return f"{text}."
    shown = ("true" if default else "false") if isinstance(default, bool) else f"{default}"
    return f"{text} (default: {'the spec' + chr(39) + 's, else ' if f.metadata['scope'] == 'spec' else ''}{shown})."


def option_parameters() -> list[inspect.Parameter]:
    """The typer parameters of the options table's flags, in the table's order.

    A value flag (``--seed N``) or a pair of switches
    (``--automaton-aware/--task-unaware``) defaults to None: not given, so
    the spec's or the YAML file's value stands. A one-way switch
    (``--shield``, ``--no-early-stop``) is a plain boolean flag that sets its
    ``flag_value`` when given.
    """
    params = []
    for name, f in FIELDS.items():
        flag = f.metadata["flag"]
        if flag is None:
            continue
        option = typer.Option(flag, help=_flag_help(name), show_default=False)
        if f.metadata["flag_value"] is not None:
            annotation, default = Annotated[bool, option], False
        else:
            annotation, default = Annotated[Optional[_PYTHON_TYPES[type_name(f)]], option], None
        params.append(inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation))
    return params


def overrides_of(values: dict[str, Any]) -> dict[str, Any]:
    """The command-line options given: option name -> value (None: not given)."""
    out = {}
    for name, value in values.items():
        set_to = FIELDS[name].metadata["flag_value"]
        out[name] = (set_to if value else None) if set_to is not None else value
    return out


def with_option_flags(command):
    """``command(..., overrides=dict)`` as a typer command that also takes the options table's flags."""
    own = inspect.signature(command, eval_str=True)
    flags = option_parameters()
    names = {p.name for p in flags}
    params = [p for p in own.parameters.values() if p.name != "overrides"]
    signature = own.replace(parameters=params + flags)

    @functools.wraps(command)
    def wrapper(**kwargs):
        options = {k: kwargs.pop(k) for k in list(kwargs) if k in names}
        return command(**kwargs, overrides=overrides_of(options))

    wrapper.__signature__ = signature
    wrapper.__annotations__ = {p.name: p.annotation for p in signature.parameters.values()}
    del wrapper.__wrapped__  # typer must read the signature above, not the wrapped function's
    return wrapper


@with_option_flags
def train(
    spec: Annotated[
        Optional[Path], typer.Argument(help="The spec file (.eth) to train on (optional with --resume).",
                                       show_default=False, metavar="SPEC")
    ] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Run folder (default: runs/<spec name>).")] = None,
    config: Annotated[
        Optional[Path], typer.Option("--config", help="A YAML file of training options (any option).")
    ] = None,
    sets: Annotated[Optional[list[str]], typer.Option(
        "--set", metavar="KEY=VALUE", help="Any training option, e.g. n_step=3 (repeatable; wins over --config, "
                                           "the flags below win over it).", show_default=False)] = None,
    resume: Annotated[
        Optional[Path], typer.Option("--resume", help="Continue the run in this folder from its checkpoint.")
    ] = None,
    plain: Annotated[bool, typer.Option("--plain", help="Plain log lines instead of the live display.")] = False,
    automaton: Annotated[
        Optional[Path], typer.Option("--automaton", metavar="FILE.hoa",
                                     help="Take the task from this HOA automaton instead of the spec's task "
                                          "(copied into the run folder; docs/hoa.md).")
    ] = None,
    *,
    overrides: dict,
) -> None:
    """Learn a policy that completes the task, never breaks a hard norm and weighs the soft ones."""
    from ethiplan.commands.extras import require

    require("ethiplan train", "train", "torch", "gymnasium")
    try:
        if sets:
            from ethiplan.spec.options import assignments

            # A flag given beside --set wins: it is the more specific of the two.
            overrides = {**assignments(sets), **{k: v for k, v in overrides.items() if v is not None}}
        _train(spec, out, config, resume, plain, overrides, automaton)
    except EthiplanError as err:
        fail(err, 2)
    except _Interrupted as stopped:
        fail(str(stopped), 130)
    except KeyboardInterrupt:  # a Ctrl-C before training began (no handler yet): nothing was written
        fail("interrupted: stopped before training began", 130)


class _Interrupted(Exception):
    """A second Ctrl-C: the run stopped at once (the message says what the folder keeps)."""


def _interrupted(folder) -> _Interrupted:
    if folder is None:
        return _Interrupted("interrupted: stopped before the run folder was created")
    return _Interrupted(f"interrupted twice: stopped at once, without a final checkpoint; {folder.path} keeps its "
                        f"last checkpoint (continue with `ethiplan train --resume {folder.path}`)")


def _train(spec_path: Optional[Path], out: Optional[Path], config_path: Optional[Path], resume: Optional[Path],
           plain: bool, overrides: dict, automaton: Optional[Path] = None) -> None:
    import torch

    import ethiplan
    from ethiplan.agent.checkpoint import RunFolder
    from ethiplan.agent.memory import with_label_history
    from ethiplan.agent.train import Trainer
    from ethiplan.compile import compile_spec
    from ethiplan.errors import RunFolderError
    from ethiplan.pipeline import optimum_reference, train_spec
    from ethiplan.runs import create_run, resume_run, setup_shield
    from ethiplan.spec import load_spec
    from ethiplan.spec.options import load_yaml, resolve, to_yaml

    yaml_options = load_yaml(config_path) if config_path is not None else {}
    given = load_spec(spec_path) if spec_path is not None else None
    if automaton is not None:
        if resume is not None:
            raise RunFolderError("--automaton starts a run; a resumed run keeps the automaton it was trained with")
        if given is None:
            raise RunFolderError("--automaton needs a SPEC (its map, labels and norms)")
        from ethiplan.automata.imported import spec_with_automaton_file

        given = spec_with_automaton_file(given, automaton)
    resumed = folder = None
    if resume is not None:
        resumed = resume_run(resume, given, yaml_options, overrides)  # takes the folder's lock
        compiled, cfg, folder_path = resumed.compiled, resumed.options, resume
        if resumed.note:
            stderr.print(f"note: {resumed.note}")
    else:
        if given is None:
            raise RunFolderError("give a SPEC to train on, or --resume DIR to continue a run")
        compiled = compile_spec(given)
        cfg = resolve(given.training, yaml_options, overrides)
        folder_path = out if out is not None else _default_out(Path(spec_path))
        RunFolder(folder_path).refuse_occupied()  # early, before the model checking and the shield
    try:
        spec = compiled.spec
        reference = optimum_reference(compiled, float(cfg.gamma))  # refuses an infeasible spec, located
        for warning in compiled.analysis_at(float(cfg.gamma)).warnings:  # check's warnings: they bear on training
            stderr.print(f"warning: {warning}", markup=False, highlight=False, soft_wrap=True)
        # Built once per spec, cached in the run folder (shield.npz); a fresh folder gets it when it is created.
        shielded = setup_shield(compiled, cfg, folder_path if resume is not None else None) if cfg.shield else None
        derived = not cfg.label_history
        cfg = with_label_history(cfg, spec, compiled.product)
        trainer = Trainer(spec, cfg, product=compiled.product, shield=shielded.shield if shielded else None)
        if resumed is not None:
            folder = resumed.folder
            resumed.restore(trainer)
            if resumed.fresh:
                stderr.print(f"note: {folder.path} has no checkpoint yet (the run was stopped before its first): "
                             "training starts again from the beginning", markup=False, highlight=False,
                             soft_wrap=True)
        else:
            extra = {"ethiplan_version": ethiplan.__version__, "torch_version": str(torch.__version__),
                     "spec": str(spec_path)}
            folder = create_run(folder_path, compiled, cfg, extra=extra,
                                shield=shielded.shield if shielded else None)
            if spec.automaton is not None:  # the run folder's spec.eth must find its HOA file
                from ethiplan.automata.imported import copy_automaton

                copy_automaton(spec, folder.path)

        from ethiplan.agent.tensorboard import LoggingFolder, open_writer

        writer, note = open_writer(folder.path, trainer.env_steps + 1 if resumed is not None else None)
        if writer is None:
            stderr.print(note, markup=False, highlight=False, soft_wrap=True)
        else:
            folder = LoggingFolder(folder, writer, trainer, to_yaml(cfg))

        live = not plain and stdout.is_terminal
        display = _Display(cfg, live)
        stop = {"requested": False}

        def on_sigint(signum, frame):
            if stop["requested"]:
                raise KeyboardInterrupt
            stop["requested"] = True

        previous = signal.signal(signal.SIGINT, on_sigint)
        try:
            if shielded is not None:
                stdout.print(f"shield: {shielded.shield.num_supports:,d} belief supports, "
                             f"{'reused' if shielded.reused else f'built in {shielded.seconds:.2f} s'} "
                             f"({folder.path / 'shield.npz'})", markup=False, highlight=False, soft_wrap=True)
            stdout.print(f"training {spec.name!r} -> {folder.path}  ({_optimum_words(reference)}; Ctrl-C stops and "
                         "keeps the checkpoint)", markup=False, highlight=False, soft_wrap=True)
            if derived:
                stdout.print(f"label window: the last {cfg.label_history} label sets (derived from the spec; "
                             "label_history sets it)", markup=False, highlight=False, soft_wrap=True)
            if cfg.teacher_margin > 0 or cfg.teacher:
                taught = []
                if cfg.teacher_margin > 0:
                    taught.append(f"the exact optimum's actions (margin {cfg.teacher_margin:g})")
                if cfg.teacher:
                    taught.append("the exact value's shaping")
                stdout.print(f"teacher: {' and '.join(taught)}, from the fully observable product the agent never "
                             "sees: a privileged diagnostic, not the paper's agent", markup=False, highlight=False,
                             soft_wrap=True)
            if cfg.torch_compile:
                stdout.print("torch_compile: the first updates compile the update (seconds; about half a minute the "
                             "first time on a machine)", markup=False, highlight=False, soft_wrap=True)
            with display:
                run = train_spec(spec, cfg, reference=reference, trainer=trainer, folder=folder,
                                 progress=display.update, stop=lambda: stop["requested"])
        finally:
            signal.signal(signal.SIGINT, previous)
    except KeyboardInterrupt:
        raise _interrupted(folder or (resumed.folder if resumed is not None else None)) from None
    finally:
        # Releases the lock too, whatever ended the run (an error, a second Ctrl-C).
        if folder is not None:
            folder.close()
        if resumed is not None:
            resumed.folder.close()
    try:
        _report(run, folder, spec, compiled.product, cfg)
    except KeyboardInterrupt:
        raise _Interrupted(f"interrupted: the report was cut short; {folder.path} holds the finished run") from None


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
                                         f"cycle {_fmt(ev['mean_cycle_length'], '{:.1f}')}/{_fmt(ev['optimal_cycle_length'], '{:g}')}")
        return table

    def update(self, p) -> None:
        if self._live is not None:
            self._live.update(self._render(p))
        elif p.event in ("log", "eval"):
            stdout.print(_line(p), markup=False, highlight=False, soft_wrap=True)


def _report(run, folder, spec, product, cfg) -> None:
    from ethiplan.eval.episodes import regions_passed

    result, trainer, evaluation = run.result, run.trainer, run.evaluation
    reference = evaluation.reference
    solved = (f"; the greedy policy first followed the optimal cycle after {result.solved_at_steps:,d} steps "
              f"({result.solved_at_seconds:.1f} s)") if result.solved_at_steps is not None else ""
    stdout.print(f"stopped ({result.status}) after {result.env_steps:,d} steps, {result.episodes:,d} episodes, "
                 f"{result.seconds:.1f} s{solved}", markup=False, highlight=False, soft_wrap=True)
    if result.status == "interrupted":
        stderr.print(f"interrupted: the checkpoint is in {folder.path}; continue with "
                     f"`ethiplan train --resume {folder.path}`", markup=False, highlight=False, soft_wrap=True)
    best = result.best_evaluation
    if best is not None:
        stdout.print(f"saved policy (policy.pt): the evaluation at {int(best['env_steps']):,d} steps "
                     f"(seed {best['seed']}): follows the optimal cycle {best['success_rate']:.0%}, satisfies the "
                     f"task {best['satisfaction_rate']:.0%}, violations {best['violations']}"
                     + (" (the moving average of the weights)" if best.get("weights") == "average" else "")
                     + audit_words(best.get("audit")),
                     markup=False, highlight=False, soft_wrap=True)
    seed = int(cfg.seed) + 12345
    assessment, ro = evaluation.evaluate(trainer, seed=seed, weights=trainer.best_state)
    s = assessment.summary
    stdout.print(f"saved policy, {s.episodes} new greedy episodes from the start (seed {seed}): follows the "
                 f"optimal cycle {s.follows.value:.0%}, satisfies the task {s.satisfaction.value:.0%}, "
                 f"violations {s.violations}, mean cycle {_fmt(s.lap_length.value, '{:.1f}')} steps "
                 f"(optimal {_steps(reference.round_length) if reference.exists else '-'})", markup=False,
                 highlight=False, soft_wrap=True)
    cells = product.pomdp.cells
    episode = assessment.episodes[0]
    steady = episode.steady_cycle(reference.rounds)
    if steady is not None:
        first, last = steady
        shown = [cells[x] for x in ro.cell[first: last + 1, 0]]
        stdout.print(f"learned cycle (episode 1): {last - first} steps through "
                     f"{', '.join(sorted(regions_passed(spec, shown[1:]))) or 'no region'} "
                     f"(optimal: {_cycle_steps(reference)} through {', '.join(sorted(reference.regions)) or 'no region'})",
                     markup=False, highlight=False, soft_wrap=True)
        legend = "learned cycle"
    else:
        shown = [cells[x] for x in ro.cell[: episode.steps + 1, 0]]
        legend = "learned path (no complete cycle)"
    listed = " ".join(f"{r},{c}" for r, c in shown[:PATH_CELLS_LISTED])
    if len(shown) > PATH_CELLS_LISTED:
        listed += f" ... ({len(shown) - PATH_CELLS_LISTED:,d} more; the map below draws them all)"
    stdout.print(f"{legend}: {listed}", markup=False, highlight=False, soft_wrap=True)
    from ethiplan.viz.text import draw_map, path_overlay

    typer.echo(draw_map(spec, [path_overlay(shown, legend=legend)]).plain(), nl=False)
    stdout.print(f"run folder: {folder.path}", markup=False, highlight=False)


PATH_CELLS_LISTED = 60
"""Cells of a learned path the summary lists (an episode of 800 steps that loops would fill a screen)."""


def _optimum_words(reference) -> str:
    """The optimal cycle in words, for the run's first line."""
    if not reference.exists:
        return "the optimal policy completes no round of the task, so no evaluation can follow an optimal cycle"
    return f"optimal cycle: {_cycle_steps(reference)} through {', '.join(sorted(reference.regions)) or 'no region'}"


def _cycle_steps(reference) -> str:
    """The optimal cycle's length in words: its steps, or under slip their mean."""
    if reference.calibrated:
        return f"{reference.cycle_length:.1f} steps on average (slip)"
    return f"{_steps(reference.cycle_length)} steps"


def _steps(x: float) -> str:
    """A count of steps as a whole number, an expected one (under slip) to two decimals."""
    return f"{int(x):,d}" if float(x).is_integer() else f"{x:,.2f}"
