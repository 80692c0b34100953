"""Training wired to its evaluation: the one call behind ``ethiplan train``, the benchmarks and ``make reproduce``.

:func:`train_spec` builds (or takes) the :class:`~ethiplan.agent.train.Trainer`,
attaches the periodic greedy evaluation (:class:`~ethiplan.eval.callback.EvalCallback`:
``eval.csv``, the best ``policy.pt``, the early stop) and runs
:func:`ethiplan.agent.train.train`. It lives above both ``agent`` and ``eval``
so that neither imports the other's caller.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from ethiplan.agent.train import Progress, Trainer, TrainResult, train
from ethiplan.eval.callback import EvalCallback
from ethiplan.eval.episodes import Reference, reference_for


@dataclass
class TrainedRun:
    """What :func:`train_spec` returns: the result, the trainer (its networks) and the evaluation callback."""

    result: TrainResult
    trainer: Trainer
    evaluation: EvalCallback


def optimum_reference(compiled, gamma: float | None = None) -> Reference:
    """The :class:`~ethiplan.eval.episodes.Reference` of a compiled spec at discount ``gamma`` (model checking;
    calibrated on the optimal policy's rollouts under slip).

    Raises:
        SpecError: the spec is infeasible (its located reason).
    """
    analysis = compiled.analysis_at(gamma)
    if not analysis.feasible:
        raise analysis.infeasibility(compiled.spec)
    return reference_for(compiled.spec, compiled.product, analysis)


def train_spec(spec, options, *, product=None, reference: Reference | None = None, shield=None,
               trainer: Trainer | None = None, folder=None, progress: Callable[[Progress], None] | None = None,
               stop: Callable[[], bool] | None = None) -> TrainedRun:
    """Train on ``spec`` with ``options`` and its periodic greedy evaluation.

    Args:
        spec: the spec; ``options`` its resolved training options.
        product: the spec's product (built when omitted).
        reference: the optimum evaluations are judged against (model checked when omitted).
        shield: a belief-support shield to train (and evaluate) under, or None.
        trainer: a resumed :class:`~ethiplan.agent.train.Trainer` (else a fresh one).
        folder: the run folder to write, or None.
        progress: gets a :class:`~ethiplan.agent.train.Progress` at each log, evaluation and checkpoint.
        stop: polled every step; True ends the run cleanly.
    """
    if trainer is None:
        trainer = Trainer(spec, options, product=product, shield=shield)
    product = trainer.product
    if reference is None:
        from ethiplan.compile import compiled_with

        reference = optimum_reference(compiled_with(spec, product), float(options.gamma))
    evaluation = EvalCallback(spec, product, reference, options, folder=folder, shield=trainer.shield)
    result = train(spec, options, trainer=trainer, callbacks=[evaluation], callback=progress, stop=stop,
                   folder=folder)
    return TrainedRun(result, trainer, evaluation)
