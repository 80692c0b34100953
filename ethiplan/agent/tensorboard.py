"""TensorBoard event files of a training run (``RUN/tb/``), with CleanRL's scalar names.

=============================  ==============================================  ==========
tag                            value                                           step
=============================  ==============================================  ==========
``charts/episodic_return``     a finished episode's return (``metrics.csv``)   env steps
``charts/episodic_length``     its length                                      env steps
``charts/epsilon``             the exploration rate at its end                 env steps
``losses/td_loss``             the latest update's TD loss                     env steps
``losses/q_values``            the latest update's mean Q(s, a) of the batch   env steps
``eval/success_rate``          greedy evaluation: follows the optimal cycle    env steps
``eval/satisfaction_rate``     greedy evaluation: satisfies the task           env steps
``eval/violations``            greedy evaluation: hard-norm violations         env steps
``confirm/...``                the same three, of a confirmation on            env steps
                               full-length episodes
``audit/...``                  the same three, of an audit (at a stop or at    env steps
                               the run's end)
``perf/env_steps_per_s``       environment steps per second since the last    env steps
                               logged episodes
``perf/updates_per_s``         gradient updates per second, likewise           env steps
=============================  ==============================================  ==========

and the resolved configuration as text (``config``). The step axis is the
environment step, so ``tensorboard --logdir runs/`` lines up every run of a
sweep. The events are written by :class:`LoggingFolder`, which wraps a
:class:`~ethiplan.agent.checkpoint.RunFolder` and logs each row the trainer
hands it (the same rows as ``metrics.csv`` and ``eval.csv``), so the learner
needs no TensorBoard code. tensorboard is an optional extra
(``ethiplan[tb]``); without it :func:`open_writer` returns a note to show
once, and the run writes no events.
"""

from __future__ import annotations

import math
from pathlib import Path

__all__ = ["LoggingFolder", "open_writer", "TB_DIR", "INSTALL_NOTE"]

TB_DIR = "tb"
INSTALL_NOTE = ("tensorboard is not installed: this run writes no TensorBoard events "
                "(pip install 'ethiplan[tb]')")


def open_writer(run_dir: str | Path, purge_step: int | None = None):
    """``(writer, note)``: a SummaryWriter on ``run_dir/tb``, or ``(None, INSTALL_NOTE)``.

    ``purge_step`` (a resumed run's env steps at its checkpoint, plus one)
    makes TensorBoard drop the events a killed session wrote after the
    checkpoint, as ``metrics.csv`` is truncated there (rows at the
    checkpoint's own step stay).
    """
    try:
        import tensorboard  # noqa: F401
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None, INSTALL_NOTE
    return SummaryWriter(log_dir=str(Path(run_dir) / TB_DIR), purge_step=purge_step or None), None


class LoggingFolder:
    """A run folder that also writes each metrics and evaluation row as TensorBoard scalars.

    Every attribute not defined here is the wrapped folder's, so it stands in
    for the folder wherever the trainer or the command uses one.
    """

    def __init__(self, folder, writer, trainer, config_text: str = "") -> None:
        self._folder, self._writer, self._trainer = folder, writer, trainer
        self._last = None  # (env_steps, updates, seconds) at the previous metrics rows
        self._last_update = -1
        if config_text:
            writer.add_text("config", "```\n" + config_text.rstrip() + "\n```", 0)

    def __getattr__(self, name):
        return getattr(self._folder, name)

    def append_metrics(self, rows: list[dict]) -> None:
        self._folder.append_metrics(rows)
        w = self._writer
        for row in rows:
            step = int(row["env_steps"])
            w.add_scalar("charts/episodic_return", float(row["return"]), step)
            w.add_scalar("charts/episodic_length", float(row["length"]), step)
            w.add_scalar("charts/epsilon", float(row["epsilon"]), step)
        last = rows[-1]
        now = (int(last["env_steps"]), int(last["updates"]), float(last["seconds"]))
        if self._last is not None and now[2] > self._last[2]:
            dt = now[2] - self._last[2]
            w.add_scalar("perf/env_steps_per_s", (now[0] - self._last[0]) / dt, now[0])
            w.add_scalar("perf/updates_per_s", (now[1] - self._last[1]) / dt, now[0])
        self._last = now
        t = self._trainer
        if t.updates != self._last_update and not math.isnan(t.last_loss):
            self._last_update = t.updates
            w.add_scalar("losses/td_loss", t.last_loss, now[0])
            w.add_scalar("losses/q_values", t.last_q, now[0])

    def append_eval(self, row: dict) -> None:
        self._folder.append_eval(row)
        step = int(row["env_steps"])
        # A confirmation on full-length episodes and an audit (ethiplan.eval.callback) have series of
        # their own.
        prefix = "audit" if row.get("audit") else "confirm" if row.get("confirmation") else "eval"
        for key in ("success_rate", "satisfaction_rate", "violations"):
            self._writer.add_scalar(f"{prefix}/{key}", float(row[key]), step)

    def flush(self) -> None:
        self._folder.flush()
        self._writer.flush()

    def close(self) -> None:
        self._folder.close()
        self._writer.close()
