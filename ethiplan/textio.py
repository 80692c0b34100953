"""Reading the text files a user or a run hands us, defensively: one place for decode and parse errors.

Every text file ethiplan reads from a run folder or a user (``spec.eth``,
``config.yaml``, ``--config FILE``, ``run.json``, ``metrics.csv``,
``eval.csv``, ``ethiplan ltl -F FILE``) goes through :func:`read_text`, and
its YAML, JSON and CSV through :func:`parse_yaml`, :func:`parse_json` and
:func:`read_csv`. A file that cannot be read, is not UTF-8, or does not parse
becomes the caller's :class:`~ethiplan.errors.EthiplanError` subclass, its
message naming the file and, where known, the line and column
(``runs/x/config.yaml:3:7: not valid YAML: ...``), so no decoding or parsing
exception ever reaches the user as a traceback.

YAML is loaded with ``yaml.safe_load`` only: a tag that would build a Python
object (``!!python/object/apply:os.system``) is refused, never run.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from ethiplan.errors import EthiplanError

ErrorType = type[EthiplanError]


def _where(path: str | Path, line: int | None = None, column: int | None = None) -> str:
    if line is None:
        return f"{path}"
    return f"{path}:{line}:{column}" if column is not None else f"{path}:{line}"


def decode_text(data: bytes, path: str | Path, error: ErrorType = EthiplanError) -> str:
    """``data`` as UTF-8 text (a leading BOM dropped).

    Raises:
        error: the bytes are not UTF-8; the message names the line, column and byte.
    """
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        start = exc.start
        line = data.count(b"\n", 0, start) + 1
        column = start - (data.rfind(b"\n", 0, start) + 1) + 1
        raise error(f"{_where(path, line, column)}: not UTF-8 text (byte 0x{data[start]:02x}); "
                    "is this the right file?") from None


def read_text(path: str | Path, error: ErrorType = EthiplanError, *, what: str = "file") -> str:
    """The UTF-8 text of ``path``.

    Args:
        path: the file.
        error: the exception class to raise (``RunFolderError`` for a run folder, ``ConfigError``, ...).
        what: how the message names the file when it cannot be read ("config file", ...).

    Raises:
        error: the file is missing or unreadable, or not UTF-8 text.
    """
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, not a {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    return decode_text(data, path, error)


def parse_yaml(text: str, path: str | Path, error: ErrorType = EthiplanError) -> Any:
    """``yaml.safe_load(text)``, its errors located in ``path``.

    Raises:
        error: not YAML, or a tag that asks for a Python object (refused, never constructed).
    """
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.constructor.ConstructorError as exc:
        mark = exc.problem_mark
        where = _where(path, mark.line + 1, mark.column + 1) if mark is not None else f"{path}"
        raise error(f"{where}: refused: {exc.problem} (only plain YAML values are read; tags that build "
                    "Python objects never run)") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = _where(path, mark.line + 1, mark.column + 1) if mark is not None else f"{path}"
        raise error(f"{where}: not valid YAML: {exc.problem or exc.context}") from None
    except yaml.YAMLError as exc:
        raise error(f"{path}: not valid YAML: {exc}") from None


def parse_json(text: str, path: str | Path, error: ErrorType = EthiplanError) -> Any:
    """``json.loads(text)``, its errors located in ``path``.

    Raises:
        error: the text is not JSON.
    """
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{_where(path, exc.lineno, exc.colno)}: not valid JSON: {exc.msg}") from None
    except RecursionError:
        raise error(f"{path}: not valid JSON: nested too deeply") from None


@dataclass(frozen=True)
class CsvTable:
    """A CSV file read by :func:`read_csv`: its header, its rows and each row's line number."""

    header: tuple[str, ...]
    rows: list[dict[str, str]]
    lines: list[int]
    partial_tail: bool
    """True if the last line had no newline (a writer was cut off, or is still writing it): it is left out."""


def read_csv(path: str | Path, error: ErrorType = EthiplanError, *, required: Sequence[str] = (),
             header: Sequence[str] | None = None, what: str = "file") -> CsvTable:
    """The rows of a CSV file with a header line.

    A last line without a newline is an append in progress (or cut off by a
    kill) and is left out; every other row must have as many cells as the header.

    Args:
        path: the file; ``error`` the exception class to raise.
        required: columns that must be in the header.
        header: the exact header the file must have (None: any that holds ``required``).
        what: how the message names the file when it cannot be read.

    Raises:
        error: unreadable, not UTF-8, no header, a missing column, or a row of the wrong width.
    """
    text = read_text(path, error, what=what)
    partial = bool(text) and not text.endswith("\n")
    body = text[: text.rfind("\n") + 1] if partial else text
    if partial and "\n" not in text:
        raise error(f"{path}: corrupt (no complete header line)")
    try:
        table = list(csv.reader(io.StringIO(body, newline="")))
    except csv.Error as exc:
        raise error(f"{path}: not valid CSV: {exc}") from None
    if not table or not table[0]:
        raise error(f"{path}: corrupt (empty: no header line)")
    head = tuple(cell.strip() for cell in table[0])
    if header is not None and head != tuple(header):
        raise error(f"{path}: corrupt (its header is not the one ethiplan writes: expected "
                    f"{','.join(header)!r}, found {','.join(head)[:200]!r})")
    missing = [k for k in required if k not in head]
    if missing:
        raise error(f"{path}: corrupt (no column {', '.join(missing)})")
    rows, lines = [], []
    for n, cells in enumerate(table[1:], start=2):
        if not cells:
            continue
        if len(cells) != len(head):
            raise error(f"{path}:{n}: corrupt row ({len(cells)} cells, the header has {len(head)})")
        rows.append(dict(zip(head, cells)))
        lines.append(n)
    return CsvTable(head, rows, lines, partial)
