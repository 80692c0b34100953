"""``ethiplan.bench.reproduce``: the table, the areas of a cycle, the README markers (no training here)."""

from __future__ import annotations

import math
from pathlib import Path

from ethiplan.product.product import build_product, translate_spec
from ethiplan.envs.rollout import rollout_spec
from ethiplan.bench.reproduce import BEGIN, END, Row, areas, cycle_areas, table, update_readme
from ethiplan.spec import load_spec
from test_eval import shuttle, spec, windowed

SPECS = Path(__file__).resolve().parent.parent / "specs"


def test_areas_leave_out_the_task_labels() -> None:
    s = load_spec(SPECS / "scenario1.eth")
    cells = [(3, c) for c in range(10)]
    assert areas(s, cells) == "4, 5"
    assert areas(s, [(5, 9)]) == "none"


def test_cycle_areas_of_the_shuttle() -> None:
    s = spec()
    product = build_product(s, translate_spec(s))
    ro = rollout_spec(s, product, windowed(shuttle, product), episodes=2, steps=40, seed=0)
    assert cycle_areas(s, product, ro) == ("m", 1.0)
    none = rollout_spec(s, product, windowed(shuttle, product), episodes=1, steps=4, seed=0)
    found, share = cycle_areas(s, product, none)
    assert found == "no cycle" and math.isnan(share)


def _row(**kw) -> Row:
    base = dict(name="scenario1", paper="4, 5", norms="hard", learned_areas="4, 5", share=0.97, optimal_areas="4, 5",
                learned_length=18.2, optimal_length=18.0, violations=0, satisfied=95, episodes=100,
                satisfaction_low=0.89, satisfaction_high=0.98, follows=93, seconds=21.4, env_steps=30048,
                status="solved", solved_at=30048)
    return Row(**{**base, **kw})


def test_table_rows() -> None:
    text = table([_row(), _row(name="scenario3", paper="6", learned_areas="no cycle", share=math.nan,
                               learned_length=math.nan, violations=2)])
    lines = text.splitlines()
    assert len(lines) == 4 and lines[0].count("|") == lines[2].count("|") == 12
    assert "| 4, 5 (97% of cycles) | 4, 5 | 18.20 / 18 | 0 | 95/100 (0.89-0.98) | 93/100 | 21 s, 30,048 | solved |" \
        in lines[2]
    assert "| no cycle | 4, 5 | - / 18 | 2 |" in lines[3]
    assert _row().matches and not _row(violations=1).matches and not _row(learned_areas="1, 2").matches


def test_update_readme_between_markers(tmp_path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n## Reproducing the paper\n\n{BEGIN}\nold\n{END}\n\n## Later\nkept\n")
    assert update_readme(readme, "new table")
    text = readme.read_text()
    assert f"{BEGIN}\nnew table\n{END}" in text and "old" not in text and text.endswith("## Later\nkept\n")
    bare = tmp_path / "bare.md"
    bare.write_text("no markers\n")
    assert not update_readme(bare, "t") and bare.read_text() == "no markers\n"
