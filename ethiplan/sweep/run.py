"""One run of a sweep: train, then evaluate the saved policy, as one record (:func:`run_one`).

The same library calls as ``ethiplan train`` and ``ethiplan eval``, in one
process and with no shelling out: the options are resolved
(:func:`ethiplan.spec.options.resolve`), the spec compiled
(:func:`ethiplan.compile.compile_spec`), the run folder created
(:func:`ethiplan.runs.create_run`), the policy trained with its periodic
evaluation and early stop (:func:`ethiplan.pipeline.train_spec`), and the
saved ``policy.pt`` reopened (:func:`ethiplan.runs.open_run`) and evaluated
from the spec's start (:func:`ethiplan.eval.report.evaluate_policy`).

The sweep's Ray task, its sequential mode, ``make bench``'s training tables
and ``make reproduce`` all call :func:`execute` (or :func:`run_one`, its
record alone), so their figures come from one code path.

A run folder that already exists is started afresh: a run is the unit a
sweep records, so one that was cut short (a killed worker, an interrupted
sweep) has nothing worth keeping. Its ``worker.json`` counts the attempts.
"""

from __future__ import annotations

import functools
import json
import math
import os
import platform
import shutil
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ethiplan.agent import checkpoint
from ethiplan.sweep.plan import SweepError

EVAL_SEED_OFFSET = 12345
"""The final evaluation's seed is the run's seed plus this (``ethiplan train``'s closing report uses the same)."""

WORKER = "worker.json"
"""The file of a run folder that says which host and process run it, and which attempt this is."""

RUN_FILES = set(checkpoint.FILES) | {WORKER}
"""Files that mark a folder as a run folder, which :func:`execute` may clear: a worker killed while
creating the folder may leave only its lock or manifest."""


def clean(value: Any) -> Any:
    """``value`` as strict JSON data: NaN and infinities as None, numpy scalars and tuples as plain Python."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if hasattr(value, "item"):  # numpy scalar
        return clean(value.item())
    return str(value)


def versions() -> dict[str, str]:
    """The versions a record names: ethiplan, torch, numpy, Python, and ray in a Ray worker."""
    import numpy
    import torch

    import ethiplan

    out = {"ethiplan": ethiplan.__version__, "torch": str(torch.__version__), "numpy": numpy.__version__,
           "python": platform.python_version()}
    ray = sys.modules.get("ray")
    if ray is not None:
        out["ray"] = ray.__version__
    return out


@functools.lru_cache(maxsize=16)
def _parsed(source: str, path: str):
    """The spec of ``source``, one object per text, so :func:`~ethiplan.compile.compile_spec` reuses its cache."""
    from ethiplan.spec import parse_spec

    return parse_spec(source, path)


def _start_folder(folder: Path) -> int:
    """Clear ``folder`` for a fresh attempt; the attempt's number (1 for a new folder)."""
    attempt = 1
    if folder.exists():
        if not folder.is_dir():
            raise SweepError(f"{folder}: exists and is not a folder")
        names = {p.name for p in folder.iterdir()}
        if names and not names & RUN_FILES and not all(checkpoint.is_temp(n) for n in names):
            raise SweepError(f"{folder}: holds files but is no run folder; refusing to clear it")
        try:
            attempt = int(json.loads((folder / WORKER).read_text(encoding="utf-8")).get("attempt", 0)) + 1
        except (OSError, ValueError, AttributeError):
            pass
        shutil.rmtree(folder)
    return attempt


@dataclass
class RunOutcome:
    """What :func:`execute` returns: the record, and the objects behind it for callers that draw or tabulate.

    Attributes:
        record: the JSON record (:func:`run_one`'s result).
        trained: the :class:`~ethiplan.pipeline.TrainedRun`.
        compiled: the spec's :class:`~ethiplan.compile.Compiled`.
        handle: the reopened run folder (:class:`~ethiplan.runs.RunHandle`; None without a folder).
        report: the final evaluation (:class:`~ethiplan.eval.report.EvalReport`; None without one).
    """

    record: dict
    trained: Any
    compiled: Any
    handle: Any = None
    report: Any = None


def execute(spec_path: str | Path, seed: int, options: dict[str, Any] | None, folder: str | Path | None,
            eval_episodes: int = 100, *, spec_source: str | None = None, eval_seed: int | None = None,
            eval_steps: int | None = None) -> RunOutcome:
    """Train one run and evaluate its saved policy.

    Args:
        spec_path: the spec file (read unless ``spec_source`` is given; named in the record either way).
        seed: the run's seed.
        options: option overrides (name -> value) on top of the spec's ``training`` section.
        folder: the run folder (created, or cleared and recreated); None trains in memory and skips
            the final evaluation.
        eval_episodes: greedy episodes of the final evaluation (0: none).
        spec_source: the spec's text, when the caller has it (a Ray worker may not see the driver's disk).
        eval_seed: the final evaluation's seed (default: ``seed + EVAL_SEED_OFFSET``).
        eval_steps: steps per evaluation episode (default: the spec's training steps, as ``ethiplan eval``).

    Raises:
        EthiplanError: a bad spec or option, an infeasible spec, a run folder that cannot be written.
    """
    import torch

    from ethiplan.agent.memory import with_label_history
    from ethiplan.compile import compile_spec
    from ethiplan.pipeline import optimum_reference, train_spec
    from ethiplan.runs import create_run, open_run
    from ethiplan.spec.options import resolve

    t0 = time.time()
    if spec_source is None:
        from ethiplan.spec import load_spec

        spec_source = load_spec(spec_path).source
    spec = _parsed(spec_source, str(spec_path))
    overrides = {**(options or {}), "seed": int(seed)}
    cfg = resolve(spec.training, None, overrides)
    compiled = compile_spec(spec)
    reference = optimum_reference(compiled, float(cfg.gamma))  # an infeasible spec fails here, located
    cfg = with_label_history(cfg, spec, compiled.product)
    run_folder, attempt = None, 1
    found = versions()
    if folder is not None:
        folder = Path(folder)
        attempt = _start_folder(folder)
        run_folder = create_run(folder, compiled, cfg, extra={"ethiplan_version": found["ethiplan"],
                                                              "torch_version": found["torch"],
                                                              "spec": str(spec_path)})
        (folder / WORKER).write_text(json.dumps({"host": socket.gethostname(), "pid": os.getpid(),
                                                 "attempt": attempt, "started": t0}) + "\n", encoding="utf-8")
    try:
        trained = train_spec(spec, cfg, product=compiled.product, reference=reference, folder=run_folder)
    finally:
        if run_folder is not None:
            run_folder.close()
    result = trained.result
    handle = report = None
    if run_folder is not None and eval_episodes > 0:
        torch.set_num_threads(int(cfg.threads))
        from ethiplan.agent.policy import NetworkPolicy
        from ethiplan.eval.report import evaluate_policy

        handle = open_run(folder, spec)
        steps = int(eval_steps) if eval_steps is not None else int(spec.training.get("steps", 800))
        policy = NetworkPolicy(handle.net, handle.shape, num_cells=compiled.product.num_cells)
        report = evaluate_policy(spec, compiled.product, compiled.analysis_at(handle.gamma), policy,
                                 episodes=int(eval_episodes), steps=steps,
                                 seed=int(eval_seed) if eval_seed is not None else int(seed) + EVAL_SEED_OFFSET,
                                 random_steps=handle.eval_random_steps, gamma=handle.gamma,
                                 spec_path=str(spec_path), run=str(folder), selected=handle.selected)
    evaluation = None
    if report is not None:
        evaluation = report.to_dict(paths=False)
        for key in ("spec", "run", "per_episode"):
            evaluation.pop(key, None)
    record = {
        "spec": str(spec_path),
        "spec_name": Path(spec_path).stem,
        "seed": int(seed),
        "status": "finished",
        "error": None,
        "overrides": overrides,
        "options": cfg.as_dict(),
        "train": {
            "status": result.status,
            "env_steps": result.env_steps,
            "episodes": result.episodes,
            "updates": result.updates,
            "seconds": result.seconds,
            "solved": result.solved_at_steps is not None,
            "solved_at_steps": result.solved_at_steps,
            "solved_at_seconds": result.solved_at_seconds,
            "best_evaluation": result.best_evaluation,
            "optimal_cycle_length": reference.cycle_length,
        },
        "eval": evaluation,
        "folder": str(folder) if folder is not None else None,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "attempt": attempt,
        "started": t0,
        "ended": time.time(),
        "seconds": time.time() - t0,
        "versions": found,
    }
    return RunOutcome(clean(record), trained, compiled, handle, report)


def run_one(spec_path: str | Path, seed: int, options: dict[str, Any] | None, folder: str | Path | None,
            eval_episodes: int = 100, **kwargs: Any) -> dict:
    """The record of one run (:func:`execute`'s arguments): train, then evaluate the saved policy.

    The record is plain JSON data: the spec, seed, option overrides and every
    resolved option, ``status: "finished"``, the training's outcome (env
    steps and seconds to the first greedy evaluation that followed the
    optimal cycle, or None), the final evaluation (``ethiplan eval --json``'s
    metrics with their intervals, without the per-episode detail), the host,
    process, attempt and versions.
    """
    return execute(spec_path, seed, options, folder, eval_episodes, **kwargs).record
