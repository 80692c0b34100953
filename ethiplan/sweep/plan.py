"""The runs of a sweep: specs x option-grid points x seeds, named and checked before any work.

A :class:`PlannedRun` is one (spec, grid point, seed). Its :attr:`~PlannedRun.id`
(``<spec>/<grid point>/seed-<n>``) names its record in ``results.jsonl`` and
its run folder (``DIR/runs/<id>``), so a resumed sweep recognises the runs it
has finished. Every option value goes through the options table's one
validator (:func:`ethiplan.spec.options.check_option`) and every run's
options are resolved here (:func:`ethiplan.spec.options.resolve`), so a bad
``--set`` or ``--grid`` is reported before Ray starts.

No torch, gymnasium or ray here.
"""

from __future__ import annotations

import hashlib
import itertools
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ethiplan.errors import EthiplanError
from ethiplan.spec.options import OptionError, resolve, text_value

DEFAULT_POINT = "default"
"""The name of the one grid point of a sweep without ``--grid``."""

RESERVED = {"seed": "give the seeds with --seeds"}
"""Options a sweep sets itself, with what to do instead."""


class SweepError(EthiplanError):
    """A sweep's arguments, output folder or Ray connection is wrong; the message says what to do."""


@dataclass(frozen=True)
class PlannedRun:
    """One run of a sweep: a spec, a point of the option grid and a seed.

    Attributes:
        spec_path: the spec file as the user named it (kept in the record).
        spec_name: the spec file's stem, the first component of :attr:`id`.
        spec_source: the spec's text (sent to the worker, which may not see the driver's disk).
        point: the grid point's name (``key=value,...`` in grid order; :data:`DEFAULT_POINT` without a grid).
        grid: the grid point's option values.
        seed: the run's seed (the ``seed`` option).
        overrides: every option the sweep sets for this run (``--set``, the grid point, the seed).
    """

    spec_path: str
    spec_name: str
    spec_source: str = field(repr=False)
    point: str
    grid: dict[str, Any]
    seed: int
    overrides: dict[str, Any]

    @property
    def id(self) -> str:
        return f"{self.spec_name}/{self.point}/seed-{self.seed}"

    @property
    def spec_sha(self) -> str:
        """SHA-256 of the spec's text: a resumed sweep refuses a record trained on another text."""
        return hashlib.sha256(self.spec_source.encode("utf-8")).hexdigest()

    def folder(self, out: str | Path) -> Path:
        """The run folder under the sweep's output folder ``out``."""
        return Path(out) / "runs" / self.spec_name / self.point / f"seed-{self.seed}"


def parse_seeds(text: str) -> list[int]:
    """``"0-9"``, ``"3"`` or ``"0,2,5-7"`` as a sorted list of distinct seeds.

    Raises:
        SweepError: not a list of non-negative integers and ranges ``A-B`` with ``A <= B``.
    """
    seeds: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
        if m is None:
            raise SweepError(f"--seeds: cannot read {part!r} in {text!r} (write seeds as 0-9, 3 or 0,2,5-7)")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise SweepError(f"--seeds: the range {part!r} is empty (write the smaller seed first)")
        seeds.update(range(lo, hi + 1))
    return sorted(seeds)


def parse_value(key: str, text: str, where: str) -> Any:
    """The value of option ``key`` written as ``text`` on the command line, typed and range-checked.

    Raises:
        SweepError: an unknown or reserved option, or a value of the wrong type or range.
    """
    if key in RESERVED:
        raise SweepError(f"{where}: a sweep sets '{key}' itself ({RESERVED[key]})")
    try:
        return text_value(key, text)
    except OptionError as exc:
        raise SweepError(f"{where}: {exc.message}" + (f" ({exc.hint})" if exc.hint else "")) from None


def _assignment(text: str, flag: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip() or not value.strip():
        raise SweepError(f"{flag}: expected KEY=VALUE{',VALUE...' if flag == '--grid' else ''}, got {text!r}")
    return key.strip(), value


def parse_sets(items: list[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` items as option values (a key given twice: the last wins, as on any command line)."""
    out: dict[str, Any] = {}
    for item in items:
        key, value = _assignment(item, "--set")
        out[key] = parse_value(key, value, f"--set {item}")
    return out


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``--grid KEY=V1,V2`` items as ``{key: [values]}`` in the order given.

    Raises:
        SweepError: a malformed item, a key given twice, a repeated value or a bad value.
    """
    out: dict[str, list[Any]] = {}
    for item in items:
        key, values = _assignment(item, "--grid")
        if key in out:
            raise SweepError(f"--grid: '{key}' is given twice (list all its values in one --grid {key}=V1,V2)")
        parsed = [parse_value(key, v, f"--grid {item}") for v in values.split(",")]
        if len(set(map(repr, parsed))) != len(parsed):
            raise SweepError(f"--grid {item}: a value is repeated")
        out[key] = parsed
    return out


def value_text(value: Any) -> str:
    """An option value as it appears in a grid point's name (``true``, ``3``, ``0.001``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def grid_points(grid: dict[str, list[Any]]) -> list[tuple[str, dict[str, Any]]]:
    """Every point of the grid's cross product, in order: ``(name, values)``."""
    if not grid:
        return [(DEFAULT_POINT, {})]
    keys = list(grid)
    points = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        values = dict(zip(keys, combo))
        points.append((",".join(f"{k}={value_text(v)}" for k, v in values.items()), values))
    return points


def plan_runs(spec_paths: list[str | Path], seeds: list[int], sets: dict[str, Any] | None = None,
              grid: dict[str, list[Any]] | None = None) -> list[PlannedRun]:
    """The runs of a sweep, specs outermost, then grid points, then seeds.

    Each spec is read and validated, and each run's options are resolved
    (the spec's ``training`` section, then ``sets``, the grid point and the
    seed), so inconsistent options are reported here.

    Raises:
        SpecError: a spec does not read or parse.
        SweepError: no spec or seed, two specs with the same file name, an
            option both set and swept, or options that do not resolve.
    """
    from ethiplan.spec import load_spec

    sets, grid = dict(sets or {}), dict(grid or {})
    if not spec_paths:
        raise SweepError("give at least one SPEC to sweep")
    if not seeds:
        raise SweepError("--seeds: no seed given")
    both = sorted(set(sets) & set(grid))
    if both:
        raise SweepError(f"option {', '.join(both)} is both set (--set) and swept (--grid); give it once")
    for key in itertools.chain(sets, grid):
        if key in RESERVED:
            raise SweepError(f"a sweep sets '{key}' itself ({RESERVED[key]})")
    names: dict[str, str] = {}
    runs = []
    points = grid_points(grid)
    for path in spec_paths:
        spec = load_spec(path)
        name = Path(path).stem
        if name in names:
            raise SweepError(f"{path}: another spec of this sweep has the same file name ({names[name]}); "
                             "the run folders are named after it, so rename one")
        names[name] = str(path)
        for point, values in points:
            for seed in seeds:
                overrides = {**sets, **values, "seed": int(seed)}
                try:
                    resolve(spec.training, None, overrides)
                except EthiplanError as err:
                    raise SweepError(f"{path}, grid point {point}: {err}") from None
                runs.append(PlannedRun(str(path), name, spec.source, point, values, int(seed), overrides))
    return runs
