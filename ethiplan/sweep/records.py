"""``results.jsonl``: one JSON line per finished run, appended by the driver alone.

Each line is written with one ``write`` on a file opened ``O_APPEND`` and
synced before the next run's record, so a driver killed at any moment leaves
whole lines, plus at most one torn last line; :func:`repair` cuts that line
off before a resumed sweep appends, and :func:`read_records` skips it. A
run may have several records (failed, then finished on ``--resume``): the
last one counts (:func:`latest`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

RESULTS = "results.jsonl"
SUMMARY = "summary.csv"

STATUSES = ("finished", "failed", "lost")
"""A record's status: the run trained and was evaluated; it raised (``error`` says what); its worker died twice."""


def append_record(path: str | Path, record: dict) -> None:
    """Append ``record`` to the JSON-lines file ``path`` as one line, atomically, and sync it to disk."""
    data = (json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n").encode("utf-8")
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        view = memoryview(data)
        while view:  # one write for any line a local file system takes whole; the loop is for the rest
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


def repair(path: str | Path) -> bool:
    """Cut a torn last line (a driver killed mid-write) off ``path``; True if there was one."""
    path = Path(path)
    if not path.exists():
        return False
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return False
    with open(path, "r+b") as fh:
        fh.truncate(data.rfind(b"\n") + 1)
    return True


def read_records(path: str | Path) -> list[dict]:
    """Every whole record of ``path`` in file order (none if it does not exist); a torn last line is skipped.

    Raises:
        SweepError: a line other than the last is not a JSON object (the file was edited or corrupted).
    """
    from ethiplan.sweep.plan import SweepError

    path = Path(path)
    if not path.exists():
        return []
    out = []
    lines = path.read_text(encoding="utf-8").split("\n")
    lines.pop()  # "" after a final newline, else the torn last line
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except ValueError:
            record = None
        if not isinstance(record, dict) or "id" not in record:
            raise SweepError(f"{path}:{number}: not a sweep record; restore the file or start another --out")
        out.append(record)
    return out


def latest(records: list[dict]) -> dict[str, dict]:
    """The last record of each run id, in the order the runs first appear."""
    out: dict[str, dict] = {}
    for record in records:
        out[record["id"]] = record  # a dict keeps a key where it first appeared
    return out


def latest_of(paths: list[str | Path]) -> list[dict]:
    """The last record of each run over the files ``paths``, read in order as one (lanes or reruns of a sweep).

    Raises:
        SweepError: a path is not a file, or one of the files is not a sweep's records (:func:`read_records`).
    """
    from ethiplan.sweep.plan import SweepError

    for path in paths:
        if not Path(path).is_file():
            raise SweepError(f"no such results file: {path} (a sweep writes DIR/results.jsonl)")
    return list(latest([r for path in paths for r in read_records(path)]).values())
