"""The shield in a run folder: ``shield.npz``, written atomically, reused on resume and eval.

The file holds the integer tables of :class:`~ethiplan.shield.graph.Shield`
and the fingerprint of what they were built from (the POMDP's supports of
motion and observation, the labels, the automaton, the start cells, the
format version). :func:`load_or_build` reuses a file whose fingerprint
matches and rebuilds (and rewrites) one that is missing, stale or unreadable:
the shield is a deterministic function of the spec, so a cache miss only
costs its construction time.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
from pathlib import Path
from typing import Sequence

import numpy as np

from ethiplan.shield.graph import MAX_SUPPORTS, Shield, _Model, build_shield, check_start_supports

FILENAME = "shield.npz"


def save_shield(shield: Shield, path: str | Path) -> Path:
    """Write ``shield`` to ``path`` atomically (a temp file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **shield.arrays())
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def load_shield(path: str | Path) -> Shield | None:
    """The shield stored at ``path``, or None if it is missing or unreadable."""
    try:
        with np.load(Path(path), allow_pickle=False) as data:
            return Shield.from_arrays({k: data[k] for k in data.files})
    except (OSError, KeyError, ValueError, IndexError, EOFError, zipfile.BadZipFile):
        return None


def model_fingerprint(product) -> str:
    """The fingerprint a shield of ``product`` carries (:attr:`Shield.fingerprint`)."""
    return _Model(product).fingerprint()


def load_or_build(product, start_sets: Sequence[Sequence[int]], folder: str | Path | None = None, *,
                  max_supports: int = MAX_SUPPORTS) -> tuple[Shield, bool]:
    """``(shield, reused)``: the folder's ``shield.npz`` if it fits, else a fresh one.

    A cached shield fits when it was built from the same model and for (at
    least) these start sets. Otherwise a shield for these start sets (and the
    cached ones, if the model is the same: training and evaluation start
    differently and share one file) is built and written to
    ``folder/shield.npz`` (when a folder is given).
    Raises what :func:`~ethiplan.shield.graph.build_shield` raises.
    """
    want = [tuple(sorted(int(c) for c in s)) for s in start_sets]
    path = Path(folder) / FILENAME if folder is not None else None
    fingerprint = model_fingerprint(product)
    if path is not None and path.exists():
        cached = load_shield(path)
        if cached is not None and cached.fingerprint == fingerprint:
            if set(want) <= set(cached.start_sets):
                check_start_supports(cached, product)
                return cached, True
            want += [s for s in cached.start_sets if s not in want]
    shield = build_shield(product, want, max_supports=max_supports)
    if path is not None:
        try:
            save_shield(shield, path)
        except OSError:
            pass  # a cache that cannot be written (a read-only run folder) only costs a rebuild
    return shield, False
