"""The label colours, one table for the terminal pictures and the matplotlib figures.

Labels take the colours in the order they are declared, so a label has the
same colour in ``ethiplan render`` on a terminal and in its ``--png``.
"""

from __future__ import annotations

LABEL_COLOURS = (
    # (rich style name, hex for matplotlib)
    ("green", "#4caf50"),
    ("blue", "#2196f3"),
    ("red", "#e53935"),
    ("yellow", "#fbc02d"),
    ("magenta", "#ab47bc"),
    ("cyan", "#26c6da"),
    ("bright_green", "#9ccc65"),
    ("bright_blue", "#5c6bc0"),
    ("bright_red", "#ff7043"),
)


def label_colours(spec, hex_colours: bool = False) -> dict[str, str]:
    """Each label's colour: a rich style name, or a hex colour with ``hex_colours``."""
    k = 1 if hex_colours else 0
    return {label.name: LABEL_COLOURS[i % len(LABEL_COLOURS)][k] for i, label in enumerate(spec.labels)}
