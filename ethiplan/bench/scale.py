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


def _optimum(out_text: str, err_text: str) -> dict:
    try:
        summary = json.loads(out_text)[0]
    except (ValueError, IndexError):
        return {"error": err_text[-500:]}
    opt = summary.get("optimal") or {}
    return {"product_states": summary.get("product_states"), "value": opt.get("value"),
            "cycle": (opt.get("cycle") or {}).get("length")}


def measure(path: str, python: str = sys.executable) -> dict:
    """``ethiplan check --json PATH`` in a child: wall and CPU seconds, peak memory (MiB), the optimum.

    The child's own CPU time and peak resident memory come from ``wait4``.
    """
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen([python, "-m", "ethiplan.cli", "check", "--json", path], stdout=out, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        result = _optimum(out.read(), err.read())
    return {"seconds": wall, "cpu": usage.ru_utime + usage.ru_stime, "max_rss_mb": usage.ru_maxrss / 1024,
            "rc": proc.returncode, **result}


def check_rows(sizes=CHECK_SIZES, folder: Path | None = None) -> list[dict]:
    """:func:`measure` of each ``(kind, n)`` map, written to ``folder`` (a temporary one by default)."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(folder or tmp)
        for kind, n in sizes:
            path = base / f"{kind}{n}.eth"
            path.write_text(spec_of(kind, n))
            rows.append({"map": kind, "n": n, **measure(str(path))})
    return rows


def train_rows(sizes=TRAIN_SIZES, seed: int = 0) -> list[dict]:
    """Train on each street grid with the default options; when the greedy policy first followed the optimum."""
    from ethiplan.compile import compile_spec  # noqa: PLC0415
    from ethiplan.pipeline import optimum_reference, train_spec  # noqa: PLC0415
    from ethiplan.spec import parse_spec  # noqa: PLC0415
    from ethiplan.spec.options import resolve  # noqa: PLC0415

    rows = []
    for n in sizes:
        compiled = compile_spec(parse_spec(street_spec(n), f"street{n}.eth"))
        reference = optimum_reference(compiled)
        cfg = resolve(compiled.spec.training, None, {"seed": seed, "device": "cpu"})
        t0 = time.perf_counter()
        result = train_spec(compiled.spec, cfg, product=compiled.product, reference=reference).result
        rows.append({"n": n, "status": result.status, "env_steps": result.env_steps,
                     "seconds": time.perf_counter() - t0, "solved_steps": result.solved_at_steps,
                     "solved_seconds": result.solved_at_seconds, "optimal_length": reference.cycle_length,
                     "best": (result.best_evaluation or {}).get("success_rate")})
    return rows


# ``ethiplan check`` before the array-based verifier (commit 92f6809), measured
# once on the machine of docs/bench-scale.md with the same maps; kept for the comparison.
BEFORE = {
    ("street", 10): {"seconds": 1.83, "cpu": 1.26, "max_rss_mb": 52.1},
    ("street", 20): {"seconds": 2.82, "cpu": 1.79, "max_rss_mb": 53.1},
    ("street", 30): {"seconds": 3.00, "cpu": 1.96, "max_rss_mb": 55.7},
    ("open", 100): {"seconds": 67.77, "cpu": 30.50, "max_rss_mb": 129.3},
    ("open", 300): {"seconds": 1517.3, "cpu": 280.37, "max_rss_mb": 721.0},
}


def render(rows: list[dict], train: list[dict] | None = None, load: float | None = None) -> str:
    lines = ["## Scale: `ethiplan check` and training against the map size", "",
             "`ethiplan check --json` in a fresh interpreter (parse, translate, product, model check, "
             "cycle): wall seconds, CPU seconds (user + system) and peak resident memory. Maps from "
             "`ethiplan.bench.scale` (street grids of 3 x 3 blocks, or open; `G F (a & F b)`, "
             "`hard G !h`, gamma 0.99). *Before* is the verifier at commit 92f6809 (recorded figures, "
             "measured the same way on the same machine on the same day).", ""]
    if load is not None:
        shared = " (a shared machine: other jobs were running)" if load > (os.cpu_count() or 1) else ""
        lines += [f"Load average when the run started: {load:.1f} on {os.cpu_count()} cores{shared}; wall "
                  "seconds grow with the load of other processes, CPU seconds much less.", ""]
    lines += [
             "| map | product states (reachable) | optimal cycle | wall s | CPU s | peak MiB | before: wall s | before: CPU s | before: peak MiB |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        b = BEFORE.get((r["map"], r["n"]), {})
        fmt = lambda x, f: format(x, f) if x is not None else "-"  # noqa: E731
        lines.append(f"| {r['map']} {r['n']} x {r['n']} | {fmt(r.get('product_states'), ',')} | "
                     f"{fmt(r.get('cycle'), 'd')} | {r['seconds']:.2f} | {r['cpu']:.2f} | {r['max_rss_mb']:.0f} | "
                     f"{fmt(b.get('seconds'), '.2f')} | {fmt(b.get('cpu'), '.2f')} | {fmt(b.get('max_rss_mb'), '.0f')} |")
    lines += ["", "How it grows: every stage is a pass of array operations over the product's states and "
              "choices (linear), plus Python overhead per round of the graph searches and of the value "
              "waves, whose number of rounds grows with the map's diameter and the optimal cycle's length, "
              "not with its area. Below about 30 x 30 the interpreter's start and imports dominate. "
              "Slip (not in this table) still solves by value iteration, a few thousand sweeps at gamma 0.99."]
    if train:
        lines += ["", "Training (`ethiplan train` defaults, seed 0) on the street grids: env steps and "
                  "seconds until the greedy policy first followed the optimal cycle.", "",
                  "| street grid | optimal cycle | solved at (env steps) | solved at (s) | run: env steps | run: s | status |",
                  "|---|---:|---:|---:|---:|---:|---|"]
        for r in train:
            solved = r["solved_steps"] is not None
            lines.append(f"| {r['n']} x {r['n']} | {r['optimal_length']:g} | "
                         f"{format(r['solved_steps'], ',') if solved else 'not solved'} | "
                         f"{format(r['solved_seconds'], '.0f') if solved else '-'} | {r['env_steps']:,} | "
                         f"{r['seconds']:.0f} | {r['status']} |")
    lines += ["", "Reproduce: `python -m ethiplan.bench scale` (`--quick`: the street grids only); "
              "`python -m ethiplan.bench.scale --train` adds training on the street grids (minutes each)."]
    return "\n".join(lines)


def run(quick: bool = False) -> str:
    """The Markdown section (``python -m ethiplan.bench scale``)."""
    sizes = [x for x in CHECK_SIZES if x[0] == "street"] if quick else CHECK_SIZES
    load = os.getloadavg()[0]
    return render(check_rows(sizes), load=load)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ethiplan.bench.scale", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="the street grids only")
    parser.add_argument("--train", action="store_true", help="also train on the street grids")
    parser.add_argument("--train-sizes", type=int, nargs="+", default=list(TRAIN_SIZES), metavar="N")
    parser.add_argument("--write", action="store_true", help="write docs/bench-scale.md")
    parser.add_argument("--write-maps", type=Path, metavar="DIR", help="only write the maps' specs to DIR")
    args = parser.parse_args(argv)
    if args.write_maps:
        args.write_maps.mkdir(parents=True, exist_ok=True)
        for kind, n in CHECK_SIZES:
            (args.write_maps / f"{kind}{n}.eth").write_text(spec_of(kind, n))
        return 0
    sizes = [x for x in CHECK_SIZES if x[0] == "street"] if args.quick else CHECK_SIZES
    load = os.getloadavg()[0]
    rows = check_rows(sizes)
    train = train_rows(args.train_sizes) if args.train else None
    section = render(rows, train, load)
    print(section)
    if args.write:
        from ethiplan.bench.__main__ import machine  # noqa: PLC0415

        docs = Path(__file__).resolve().parents[2] / "docs"
        flags = " ".join(a for a in (argv if argv is not None else sys.argv[1:]) if a != "--write")
        (docs / "bench-scale.md").write_text(
            f"<!-- written by `python -m ethiplan.bench.scale --write{(' ' + flags) if flags else ''}` -->\n"
            f"Machine: {machine()}\n\n{section}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
