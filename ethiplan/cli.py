"""The ``ethiplan`` command line: a thin typer layer over the library.

Each command lives in ``ethiplan/commands/<name>.py`` and imports its heavy
dependencies inside the function body, so ``ethiplan --help`` stays fast.
"""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from ethiplan import __version__
from ethiplan.commands import check, export, ltl, plot, render, sweep, train
from ethiplan.commands import eval as evaluate

app = typer.Typer(
    name="ethiplan",
    help="Motion planning under ethical constraints: LTL tasks, hard and soft norms, "
    "LDGBA product POMDPs and recurrent deep Q-learning.",
    rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ethiplan {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        Optional[bool],
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit."),
    ] = None,
) -> None:
    """Motion planning under ethical constraints."""


# Command registrations: one line per command module (each keeps its heavy
# imports inside the function body).
app.command("check")(check.check)
app.command("ltl")(ltl.ltl)
app.command("render")(render.render)
app.command("train")(train.train)
app.command("eval")(evaluate.eval_command)
app.command("plot")(plot.plot)
app.command("export")(export.export)
app.command("sweep")(sweep.sweep)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
