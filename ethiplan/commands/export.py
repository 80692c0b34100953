"""``ethiplan export RUN --onnx policy.onnx``: a trained policy for deployment without PyTorch."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ethiplan.commands.common import fail, stdout
from ethiplan.errors import EthiplanError, MissingExtraError


def export(
    run: Annotated[Path, typer.Argument(help="The run folder (from `ethiplan train`).", show_default=False,
                                        metavar="RUN")],
    onnx: Annotated[Path, typer.Option("--onnx", metavar="FILE",
                                       help="Write the Q-network, inputs encoded and actions masked, as ONNX.")],
    json_path: Annotated[
        Optional[Path], typer.Option("--json", metavar="FILE",
                                     help="Where the encoding goes (default: policy.json beside the model).")
    ] = None,
) -> None:
    """Export a run's policy: ONNX model plus policy.json (cells, label bits, windows, actions)."""
    from ethiplan.agent.export import export_onnx
    from ethiplan.commands.extras import require

    require("ethiplan export", "train", "torch")
    require("ethiplan export --onnx", "onnx", "onnx")

    try:
        info = export_onnx(run, onnx, json_path)
    except MissingExtraError as err:
        fail(err, 2)
    except EthiplanError as err:
        fail(err)
    stdout.print(f"wrote {onnx} ({len(info['actions'])} actions, inputs "
                 f"{', '.join(info['inputs'])}) and {json_path or onnx.with_name('policy.json')}",
                 markup=False, highlight=False)
