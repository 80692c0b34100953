"""``ethiplan export RUN --onnx policy.onnx``: a trained policy for deployment without PyTorch."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ethiplan.commands.common import fail, stdout
from ethiplan.errors import EthiplanError


def export(
    run: Annotated[Optional[Path], typer.Argument(
        help="The run folder (from `ethiplan train`).",
        show_default=False, metavar="RUN")] = None,
    onnx: Annotated[Path, typer.Option("--onnx", metavar="FILE",
                                       help="Write the Q-network, inputs encoded and actions masked, as ONNX.")] = ...,
    run_option: Annotated[Optional[Path], typer.Option(
        "--run", metavar="DIR", help="The run folder, named as `eval` and `render` name it (instead of RUN).",
        show_default=False)] = None,
    json_path: Annotated[
        Optional[Path], typer.Option("--json", metavar="FILE",
                                     help="Where the encoding goes (default: policy.json beside the model).")
    ] = None,
) -> None:
    """Export a run's policy: ONNX model plus policy.json (cells, label bits, windows, actions)."""
    from ethiplan.agent.export import export_onnx
    from ethiplan.commands.extras import require

    if run is None and run_option is None:
        fail("ethiplan export: which run? Name its folder: ethiplan export RUN --onnx FILE "
             "(or --run RUN)")
    if run is not None and run_option is not None and run != run_option:
        fail(f"ethiplan export: two run folders, {run} and --run {run_option}; name one")
    run = run if run is not None else run_option

    require("ethiplan export", "train", "torch")
    require("ethiplan export --onnx", "onnx", "onnx")

    try:
        from ethiplan.runs import open_run

        info = export_onnx(open_run(run), onnx, json_path)
    except EthiplanError as err:  # a missing extra, a missing or damaged run folder: bad input
        fail(err, 2)
    stdout.print(f"wrote {onnx} ({len(info['actions'])} actions, inputs "
                 f"{', '.join(info['inputs'])}) and {json_path or onnx.with_name('policy.json')}",
                 markup=False, highlight=False)
