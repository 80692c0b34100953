"""How ``ethiplan check`` grows with the map (``python -m ethiplan.bench scale``).

:func:`open_spec` and :func:`street_spec` write specs of any size in the spec
language: an open ``n x n`` map or a street grid (3 x 3 blocks of buildings
between one-cell streets), ``a`` in the top-left corner, ``b`` in the
bottom-right one, a prohibited cell ``h`` in the middle, start bottom-left,
``G F (a & F b)``, ``hard G !h``, gamma 0.99; the street grid adds a soft
penalty on the left avenue, so that the optimum trades it off against a detour.

:func:`run` times ``ethiplan check`` on each map in a fresh interpreter
(wall seconds and maximal resident memory, from ``getrusage`` of the child)
and returns a Markdown table. ``--train`` adds, per street grid, the env
steps and seconds until the greedy policy of ``ethiplan train`` first follows
the optimal cycle (default options, one seed): minutes per map.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHECK_SIZES = (("street", 10), ("street", 20), ("street", 30), ("open", 100), ("open", 300))
TRAIN_SIZES = (10, 20, 30)


def _spec_text(name: str, rows: list[list[str]], extra_labels: str = "", soft: str = "") -> str:
    n = len(rows)
    body = "\n".join("  " + " ".join(r) for r in rows)
    return (f'name "{name}"\nmap {{\n{body}\n}}\nstart ({n - 1}, 0)\n'
            f"labels {{\n  a: a\n  b: b\n  h: h\n{extra_labels}}}\n"
            "actions 4\nmotion deterministic\nobservation 0.9\n"
            f"task G F (a & F b)\nhard G !h\n{soft}"
            "rewards {\n  accept 1.0\n  step -0.01\n}\ntraining {\n  gamma 0.99\n}\n")


def open_spec(n: int) -> str:
    """An open ``n x n`` map (see the module docstring)."""
    rows = [["."] * n for _ in range(n)]
    rows[0][0], rows[n - 1][n - 1], rows[n // 2][n // 2] = "a", "b", "h"
    return _spec_text(f"open {n} x {n}", rows)


def street_spec(n: int, block: int = 3) -> str:
    """An ``n x n`` street grid (see the module docstring)."""
    def street(i: int) -> bool:
        return i % (block + 1) == 0 or i == n - 1

    rows = [["." if street(r) or street(c) else "#" for c in range(n)] for r in range(n)]
    rows[0][0], rows[n - 1][n - 1] = "a", "b"
    m = min((i for i in range(n) if street(i)), key=lambda i: abs(i - n // 2))
    # the prohibited cell closes the crossing in the middle of the map
    rows[m][m] = "h"
    # the left avenue is penalised: going down it from a costs more than a detour
    for r in range(1, n - 1):
        rows[r][0] = "p"
    return _spec_text(f"street grid {n} x {n}", rows, "  p: p\n", "soft p -0.02\n")


def spec_of(kind: str, n: int) -> str:
    return open_spec(n) if kind == "open" else street_spec(n)


def measure_check(path: str, python: str = sys.executable, env: dict | None = None) -> dict:
    """``ethiplan check --json PATH`` in a child: wall seconds, max RSS (MB), the optimum."""
    t0 = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    proc = subprocess.run([python, "-m", "ethiplan.cli", "check", "--json", path],
                          capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    out: dict = {"seconds": wall, "max_rss_mb": rss / 1024 if rss > before else None, "rc": proc.returncode}
    try:
        summary = json.loads(proc.stdout)[0]
        opt = summary.get("optimal") or {}
        out.update(product_states=summary.get("product_states"), value=opt.get("value"),
                   cycle=(opt.get("cycle") or {}).get("length"))
    except (ValueError, IndexError, KeyError):
        out["error"] = proc.stderr[-500:]
    return out
