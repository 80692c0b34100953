"""Pictures with matplotlib: the route panels (Figs. 3, 5-7) and the learning curve (Fig. 4).

matplotlib is an optional extra (``pip install ethiplan[plot]``), imported
inside the functions; without it they raise :class:`PlotUnavailable`. The
figures are built on ``matplotlib.figure.Figure`` directly (no pyplot, so no
global figure state) and written by the file's suffix (``.png``, ``.svg``,
``.pdf``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ethiplan.errors import EthiplanError, RunFolderError
from ethiplan.spec.model import FREE, OBSTACLE, Spec
from ethiplan.viz import palette

INSTALL_HINT = "pip install 'ethiplan[plot]'"

OBSTACLE_COLOUR = "#424242"
FREE_COLOUR = "#ffffff"
UNLABELLED_COLOUR = "#e0e0e0"
PATH_COLOUR = "#6a1b9a"
VIOLATION_COLOUR = "#d50000"


class PlotUnavailable(EthiplanError):
    """matplotlib is not installed."""


def _matplotlib():
    try:
        import matplotlib
        from matplotlib.figure import Figure
    except ImportError:
        raise PlotUnavailable(f"drawing pictures needs matplotlib, which is not installed: {INSTALL_HINT}") from None
    del matplotlib
    return Figure


def _save(fig, out: Path) -> Path:
    out = Path(out)
    suffix = out.suffix.lower().lstrip(".")
    if suffix not in ("png", "svg", "pdf"):
        raise EthiplanError(f"{out}: unknown picture format '{out.suffix}' (use .png, .svg or .pdf)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, format=suffix, dpi=120, bbox_inches="tight",
                    metadata={"Software": None} if suffix == "png" else None)
    except OSError as exc:
        raise EthiplanError(f"{out}: cannot write the picture: {exc.strerror or exc}") from None
    return out


def label_colours(spec: Spec) -> dict[str, str]:
    return palette.label_colours(spec, hex_colours=True)


def _draw_map(ax, spec: Spec) -> None:
    from matplotlib.colors import to_rgb

    grid = spec.grid
    colours = label_colours(spec)
    region_colour = {}
    for label in spec.labels:
        for region in label.regions:
            region_colour.setdefault(region, colours[label.name])
    image = np.ones((grid.height, grid.width, 3))
    for r, row in enumerate(grid.rows):
        for c, sym in enumerate(row):
            if sym == OBSTACLE:
                colour = OBSTACLE_COLOUR
            elif sym == FREE:
                colour = FREE_COLOUR
            else:
                colour = region_colour.get(sym, UNLABELLED_COLOUR)
            image[r, c] = to_rgb(colour)
    ax.imshow(image, interpolation="nearest")
    for r, row in enumerate(grid.rows):
        for c, sym in enumerate(row):
            if sym not in (FREE, OBSTACLE):
                ax.text(c, r, sym, ha="center", va="center", fontsize=9, color="#212121", alpha=0.55)
    ax.set_xticks(np.arange(-0.5, grid.width, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, grid.height, 1), minor=True)
    ax.grid(which="minor", color="#9e9e9e", linewidth=0.4)
    ax.tick_params(which="both", length=0, labelsize=7)
    ax.set_xticks(range(grid.width))
    ax.set_yticks(range(grid.height))


def _draw_path(ax, cells, violations, mark_start: bool) -> None:
    for (r0, c0), (r1, c1) in zip(cells, cells[1:]):
        if (r0, c0) == (r1, c1):
            continue
        # Keep to a lane (offset across the move), so a corridor run both ways shows both directions.
        dr, dc = np.sign(r1 - r0), np.sign(c1 - c0)
        oy, ox = -0.14 * dc, 0.14 * dr
        ax.annotate("", xy=(c1 + ox, r1 + oy), xytext=(c0 + ox, r0 + oy),
                    arrowprops={"arrowstyle": "-|>", "color": PATH_COLOUR, "lw": 1.6, "shrinkA": 3, "shrinkB": 3})
    if cells:
        if mark_start:
            ax.plot(cells[0][1], cells[0][0], marker="o", markersize=9, color="black", markerfacecolor="white")
        ax.plot(cells[-1][1], cells[-1][0], marker="*", markersize=13, color=PATH_COLOUR)
    for r, c in violations:
        ax.plot(c, r, marker="X", markersize=12, color=VIOLATION_COLOUR)


def _legend(fig, spec: Spec) -> None:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=colour, edgecolor="#9e9e9e", label=f"label {name}: {' '.join(label.regions)}")
               for (name, colour), label in zip(label_colours(spec).items(), spec.labels)]
    handles += [
        Patch(facecolor=OBSTACLE_COLOUR, label="obstacle"),
        Patch(facecolor=UNLABELLED_COLOUR, edgecolor="#9e9e9e", label="region without a label"),
        Line2D([], [], color=PATH_COLOUR, lw=1.6, marker=">", label="route"),
        Line2D([], [], color="black", marker="o", markerfacecolor="white", lw=0, label="start"),
        Line2D([], [], color=PATH_COLOUR, marker="*", lw=0, markersize=11, label="end of the leg"),
        Line2D([], [], color=VIOLATION_COLOUR, marker="X", lw=0, markersize=10, label="hard-norm violation"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(4, len(handles)), fontsize=8, frameon=False)


def _panels_figure(spec: Spec, panels, title: str):
    """``panels``: (title, cells, violations, mark_start) per map."""
    Figure = _matplotlib()
    n = len(panels)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    g = spec.grid
    cell = 0.32
    # Constrained layout makes room for the titles and the legend below ("outside lower center").
    fig = Figure(figsize=(cols * (g.width * cell + 0.5), rows * (g.height * cell + 0.8) + 1.2), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i >= n:
            ax.set_axis_off()
            continue
        head, cells, violations, mark_start = panels[i]
        _draw_map(ax, spec)
        _draw_path(ax, list(cells), list(violations), mark_start)
        ax.set_title(head, fontsize=9)
    fig.suptitle(title, fontsize=10)
    _legend(fig, spec)
    return fig


def map_figure(spec: Spec, out: Path) -> Path:
    """The map alone (regions coloured by label), written to ``out``."""
    return _save(_panels_figure(spec, [("", (), (), False)], spec.name), out)


def route_figure(spec: Spec, route, out: Path, title: str) -> Path:
    """The legs of a :class:`~ethiplan.viz.routes.Route`, one panel each, written to ``out``."""
    from ethiplan.viz.routes import _leg_header

    panels = [("\n".join(_leg_header(spec, i, leg, route)), leg.cells, leg.violations, i == 0)
              for i, leg in enumerate(route.legs)]
    return _save(_panels_figure(spec, panels, title), out)


def comparison_figure(spec: Spec, learned, optimal, out: Path, title: str) -> Path:
    """The learned and the optimal steady cycles side by side, written to ``out``."""
    panels = []
    for name, route in (("learned", learned), ("optimal", optimal)):
        cells = route.cycle or tuple(c for leg in route.legs for c in leg.cells)
        head = f"{name} cycle\n{route.cycle_moves} steps" if route.cycle else f"{name}: no steady cycle"
        panels.append((head, cells, tuple(c for leg in route.legs for c in leg.violations), False))
    return _save(_panels_figure(spec, panels, title), out)


# -- the learning curve (Fig. 4) ------------------------------------------------

def read_metrics(run: str | Path) -> dict[str, np.ndarray]:
    """``episode``, ``return`` and ``epsilon`` (and ``env_steps`` if present) of a run's metrics.csv.

    Rows are sorted by episode number. Raises :class:`RunFolderError` for a
    missing or corrupt file.
    """
    if not Path(run).exists():
        raise RunFolderError(f"{run}: no such run folder")
    path = Path(run) / "metrics.csv" if Path(run).is_dir() else Path(run)
    if not path.is_file():
        raise RunFolderError(f"{path}: no such file (is {Path(run)} an `ethiplan train` run folder?)")
    from ethiplan.textio import read_csv

    # A last line without a newline is a row the training is still writing: left out.
    table = read_csv(path, RunFolderError, required=("episode", "return", "epsilon"), what="log")
    keys = [k for k in ("episode", "return", "epsilon", "env_steps") if k in table.header]
    data: dict[str, list[float]] = {k: [] for k in keys}
    for line, row in zip(table.lines, table.rows):
        try:
            values = {k: float(row[k]) for k in keys}
        except (TypeError, ValueError):
            raise RunFolderError(f"{path}:{line}: corrupt row {str(row)[:200]}") from None
        if not all(math.isfinite(v) for v in values.values()):
            raise RunFolderError(f"{path}:{line}: corrupt row {str(row)[:200]} (not a finite number)")
        for k in keys:
            data[k].append(values[k])
    if not data["episode"]:
        raise RunFolderError(f"{path}: no episodes yet (the run has not finished one)")
    order = np.argsort(np.asarray(data["episode"]), kind="stable")
    return {k: np.asarray(v)[order] for k, v in data.items()}


def learning_curve_data(returns: np.ndarray, block: int = 10, window: int = 50):
    """Fig. 4's two lines: the mean return of every ``block`` episodes, and the ``window``-episode moving average.

    Returns ``(block_x, block_mean, moving_x, moving_mean)``; ``x`` is the
    episode number (1-based) of each value's last episode.
    """
    r = np.asarray(returns, dtype=np.float64)
    nb = len(r) // block
    block_mean = r[: nb * block].reshape(nb, block).mean(axis=1) if nb else np.zeros(0)
    block_x = np.arange(1, nb + 1) * block
    if len(r) >= window:
        c = np.concatenate(([0.0], np.cumsum(r)))
        moving = (c[window:] - c[:-window]) / window
        moving_x = np.arange(window, len(r) + 1)
    else:
        moving, moving_x = np.zeros(0), np.zeros(0, dtype=np.int64)
    return block_x, block_mean, moving_x, moving


def learning_curve(run: str | Path, out: Path, title: str = "") -> Path:
    """Fig. 4 of the paper for a run folder: rewards (top) and the epsilon schedule (bottom)."""
    Figure = _matplotlib()
    data = read_metrics(run)
    bx, bm, mx, mm = learning_curve_data(data["return"])
    fig = Figure(figsize=(7.5, 5.2))
    ax, ax2 = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(bx, bm, color="#90caf9", lw=1.0, label="average accumulated reward, every 10 episodes")
    if len(mm):
        ax.plot(mx, mm, color="#0d47a1", lw=1.8, label="50-episode moving average")
    ax.set_ylabel("accumulated reward per episode")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    ax2.plot(np.arange(1, len(data["epsilon"]) + 1), data["epsilon"], color="#e65100", lw=1.2)
    ax2.set_ylabel("epsilon")
    ax2.set_xlabel("episode")
    ax2.set_ylim(0, 1.05)
    ax2.grid(alpha=0.3)
    fig.suptitle(title or f"learning curve: {Path(run)}", fontsize=10)
    return _save(fig, out)
