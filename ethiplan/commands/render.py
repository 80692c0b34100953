"""``ethiplan render SPEC``: draw the map, its regions, labels and start; and routes over it.

``--run DIR`` draws the learned route of a trained policy as the paper's
Figs. 3, 5-7 (one panel per leg, :mod:`ethiplan.viz.routes`), ``--optimal`` the
exact optimal route, ``--compare DIR`` the learned and the optimal cycles side
by side; ``--png``/``--svg`` write the same figure with matplotlib.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ethiplan.commands.common import fail, stdout
from ethiplan.errors import EthiplanError, RunFolderError, SpecError
from ethiplan.viz.text import draw_map
from ethiplan.spec import load_spec


def _show(figure, plain: bool) -> None:
    if plain or not stdout.is_terminal:
        # Through typer.echo: rich would re-wrap or style the text.
        typer.echo(figure.plain(), nl=False)
        return
    from rich.text import Text

    text = Text()
    for piece, style in figure.segments():
        text.append(piece, style=style or None)
    stdout.print(text, soft_wrap=True, end="")


def render(
    spec: Annotated[Path, typer.Argument(help="The spec file (.eth) to draw.", show_default=False, metavar="SPEC")],
    plain: Annotated[
        bool, typer.Option("--plain", help="Plain ASCII, no colour (the default when stdout is not a terminal).")
    ] = False,
    run: Annotated[
        Optional[Path], typer.Option("--run", help="Draw the learned route of this run folder, one panel per leg.")
    ] = None,
    optimal: Annotated[bool, typer.Option("--optimal", help="Draw the exact optimal route (model checking).")] = False,
    compare: Annotated[
        Optional[Path], typer.Option("--compare", help="Draw this run's learned cycle and the optimal one side by side.")
    ] = None,
    png: Annotated[Optional[Path], typer.Option("--png", help="Also write the figure as a PNG (matplotlib).")] = None,
    svg: Annotated[Optional[Path], typer.Option("--svg", help="Also write the figure as an SVG (matplotlib).")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the drawn episode (observation noise, random steps).")] = 0,
    steps: Annotated[
        Optional[int], typer.Option("--steps", help="Steps of the drawn episode (default: enough for a few cycles).")
    ] = None,
) -> None:
    """Draw a spec's map: obstacles, regions coloured by label, the start, and a legend; or a route over it.

    With --run, --optimal or --compare, exits 2 for a run folder that is
    missing, corrupt or trained on another spec.
    """
    chosen = [name for name, on in (("--run", run is not None), ("--optimal", optimal),
                                    ("--compare", compare is not None)) if on]
    if len(chosen) > 1:
        raise typer.BadParameter(f"choose one of {', '.join(chosen)}", param_hint="'--run/--optimal/--compare'")
    if seed < 0:
        raise typer.BadParameter(f"must be at least 0, got {seed}", param_hint="'--seed'")
    if steps is not None and steps < 1:
        raise typer.BadParameter(f"must be at least 1, got {steps}", param_hint="'--steps'")
    try:
        loaded = load_spec(spec)
    except SpecError as err:
        fail(err)
    if not chosen:
        picture = draw_map(loaded)
        _show(picture, plain)
        _pictures(png, svg, lambda out: _map_png(loaded, out))
        return
    try:
        figure, draw = _route_figure(loaded, run or compare, optimal, compare is not None, seed, steps,
                                     width=100 if plain or not stdout.is_terminal else stdout.width)
    except RunFolderError as err:
        fail(err, 2)
    except EthiplanError as err:
        fail(err)
    _show(figure, plain)
    _pictures(png, svg, draw)


def _pictures(png: Optional[Path], svg: Optional[Path], draw) -> None:
    for out in (png, svg):
        if out is None:
            continue
        try:
            written = draw(out)
        except EthiplanError as err:
            fail(err)
        typer.echo(f"wrote {written}")


def _map_png(spec, out: Path) -> Path:
    from ethiplan.viz.mpl import map_figure

    return map_figure(spec, out)


def _route_figure(spec, run: Optional[Path], optimal: bool, compare: bool, seed: int, steps: Optional[int],
                  width: int):
    """The text figure and a function that writes the same figure to a file."""
    import math

    from ethiplan.compile import compile_spec
    from ethiplan.envs.rollout import rollout_spec
    from ethiplan.eval.episodes import reference_of
    from ethiplan.eval.routes import route_of
    from ethiplan.verify.policy import OptimalPolicy
    from ethiplan.viz.routes import draw_comparison, draw_route

    compiled = compile_spec(spec)
    product = compiled.product
    loaded = None
    if run is not None:
        from ethiplan.commands.extras import require

        require("ethiplan render --run", "train", "torch")
        import torch

        from ethiplan.runs import open_run

        torch.set_num_threads(1)
        loaded = open_run(run, spec)
    analysis = compiled.analysis_at(loaded.gamma if loaded else None)
    if not analysis.feasible:
        raise EthiplanError(f"{spec.path}: no optimal route: {analysis.reason}")
    opt = reference_of(analysis)
    p = loaded.eval_random_steps if loaded else 0
    per_cycle = 0 if math.isnan(opt.cycle_length) else math.ceil(opt.cycle_length)
    n = steps or max(1, min(int(spec.training.get("steps", 800)), p + opt.prefix_length + 4 * per_cycle + 10))
    best = route_of(spec, product, rollout_spec(spec, product, OptimalPolicy(analysis), episodes=1, steps=n,
                                                seed=seed), 0, opt.rounds)
    if loaded is None:
        title = f"{spec.name}: the optimal route (model checking, fully observable)"
        figure = draw_route(spec, best, title, width)

        def draw(out: Path) -> Path:
            from ethiplan.viz.mpl import route_figure

            return route_figure(spec, best, out, title)

        return figure, draw
    from ethiplan.agent.policy import NetworkPolicy

    ro = rollout_spec(spec, product, NetworkPolicy(loaded.net, loaded.shape, num_cells=product.num_cells),
                      episodes=1, steps=n, random_steps=loaded.eval_random_steps, seed=seed)
    learned = route_of(spec, product, ro, 0, opt.rounds)
    if compare:
        title = f"{spec.name}: learned ({run}) and optimal cycles"
        figure = draw_comparison(spec, learned, best, title, width)

        def draw(out: Path) -> Path:
            from ethiplan.viz.mpl import comparison_figure

            return comparison_figure(spec, learned, best, out, title)

        return figure, draw
    prefix = f", first {loaded.eval_random_steps} steps random" if loaded.eval_random_steps else ""
    title = f"{spec.name}: the learned route ({run}, seed {seed}{prefix})"
    figure = draw_route(spec, learned, title, width)

    def draw(out: Path) -> Path:
        from ethiplan.viz.mpl import route_figure

        return route_figure(spec, learned, out, title)

    return figure, draw
