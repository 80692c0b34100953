"""Benchmarks (`make bench`, `python -m ethiplan.bench`): figures for the docs, never tests.

Each topic is a module here with ``run(quick: bool) -> str`` returning a
Markdown section (a heading, a table, the command that reproduces it).
``__main__`` runs the topics, prints the sections, and with ``--write``
stores them in ``docs/benchmarks.md`` under a note of the machine they ran on.
"""

TOPICS = (
    "ethiplan.bench.ltl",
    "ethiplan.bench.env",
    "ethiplan.bench.train",
    "ethiplan.bench.shield",
    "ethiplan.bench.sweep",
    "ethiplan.bench.scale",
    "ethiplan.bench.peers",
)

SLOW_TOPICS = ("ethiplan.bench.peers",)
"""Topics run only when named (``python -m ethiplan.bench peers``): hours at the full budget."""
