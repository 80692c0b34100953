"""``ethiplan render SPEC``: draw the map, its regions, labels and start."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ethiplan.commands.common import fail, stdout
from ethiplan.errors import SpecError
from ethiplan.render import draw_map
from ethiplan.spec import load_spec


def render(
    spec: Annotated[Path, typer.Argument(help="The spec file (.eth) to draw.", show_default=False, metavar="SPEC")],
    plain: Annotated[
        bool, typer.Option("--plain", help="Plain ASCII, no colour (the default when stdout is not a terminal).")
    ] = False,
) -> None:
    """Draw a spec's map: obstacles, regions coloured by label, the start, and a legend."""
    try:
        picture = draw_map(load_spec(spec))
    except SpecError as err:
        fail(err)
    if plain or not stdout.is_terminal:
        # Through typer.echo: rich would re-wrap or style the text.
        typer.echo(picture.plain(), nl=False)
        return
    from rich.text import Text

    text = Text()
    for piece, style in picture.segments():
        text.append(piece, style=style or None)
    stdout.print(text, soft_wrap=True, end="")
