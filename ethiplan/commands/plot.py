"""``ethiplan plot DIR``: the learning curve of a run (the paper's Fig. 4), with matplotlib."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ethiplan.commands.common import fail, stdout
from ethiplan.errors import EthiplanError


def plot(
    run: Annotated[Path, typer.Argument(help="The run folder of `ethiplan train`.", show_default=False, metavar="DIR")],
    out: Annotated[
        Optional[Path], typer.Option("--out", help="The picture to write, .png or .svg (default: DIR/learning-curve.png).")
    ] = None,
) -> None:
    """Draw a run's learning curve (the paper's Fig. 4) and its epsilon schedule.

    The average accumulated reward of every 10 episodes (light), its
    50-episode moving average (dark), and epsilon below. Needs matplotlib (`pip install 'ethiplan[plot]'`).
    """
    from ethiplan.viz.mpl import learning_curve

    target = out if out is not None else run / "learning-curve.png"
    try:
        written = learning_curve(run, target)
    except EthiplanError as err:  # a run folder missing or corrupt, no matplotlib, a bad --out: all exit 2
        fail(err)
    stdout.print(f"wrote {written}", markup=False, highlight=False)
