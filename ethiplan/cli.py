"""The ``ethiplan`` command line: a thin typer layer over the library.

Each command lives in ``ethiplan/commands/<name>.py`` and imports its heavy
dependencies inside the function body, so ``ethiplan --help`` stays fast.
"""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from ethiplan import __version__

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


# Command registrations: one line per command module.
app.command("check")(__import__("ethiplan.commands.check", fromlist=["check"]).check)
app.command("ltl")(__import__("ethiplan.commands.ltl", fromlist=["ltl"]).ltl)
app.command("render")(__import__("ethiplan.commands.render", fromlist=["render"]).render)
app.command("train")(__import__("ethiplan.commands.train", fromlist=["train"]).train)
app.command("eval")(__import__("ethiplan.commands.eval", fromlist=["eval_command"]).eval_command)
app.command("plot")(__import__("ethiplan.commands.plot", fromlist=["plot"]).plot)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
