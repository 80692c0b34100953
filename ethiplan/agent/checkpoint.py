"""The run folder of ``ethiplan train``: atomic checkpoints, metrics, resume.

A run folder holds:

* ``spec.eth``: a copy of the spec the run trains on;
* ``config.yaml``: every resolved option, plus the ethiplan and torch versions;
* ``metrics.csv``: one row per finished training episode
  (:data:`~ethiplan.agent.train.METRIC_FIELDS`, a ``violations`` column among them);
* ``eval.csv``: one row per greedy evaluation;
* ``checkpoint.pt``: state dicts only (networks, optimiser, replay memory,
  RNG state, counters), written to a temporary file and renamed into place
  (``os.replace``), so a kill never leaves a half-written checkpoint;
* ``policy.pt``: the weights of the best greedy policy and the network shape.

Files are loaded with ``torch.load(weights_only=True)``. A missing or corrupt
file raises :class:`~ethiplan.errors.RunFolderError` with a clear message.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from ethiplan.errors import RunFolderError

SPEC = "spec.eth"
CONFIG = "config.yaml"
METRICS = "metrics.csv"
EVAL = "eval.csv"

METRIC_FIELDS = ("episode", "env", "env_steps", "updates", "seconds", "return", "length",
                 "accepting", "rounds", "violations", "epsilon")
"""The columns of ``metrics.csv`` (one row per finished training episode)."""

EVAL_FIELDS = ("env_steps", "updates", "seconds", "seed", "episodes", "steps", "success_rate",
               "satisfaction_rate", "violation_free_rate", "violations", "mean_return", "mean_discounted_return",
               "mean_cycle_length", "optimal_cycle_length", "best")
"""The columns of ``eval.csv`` (one row per greedy evaluation; ``best`` marks the rows whose policy
became the saved ``policy.pt``, the last such row is the one saved)."""
CHECKPOINT = "checkpoint.pt"
POLICY = "policy.pt"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def torch_save_atomic(obj, path: Path) -> None:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def torch_load(path: Path) -> dict:
    """A ``.pt`` file of a run folder, loaded safely.

    Raises:
        RunFolderError: the file is missing, truncated or not a checkpoint.
    """
    import torch

    if not path.is_file():
        raise RunFolderError(f"{path}: no such file (is this an `ethiplan train` run folder?)")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged file
        raise RunFolderError(
            f"{path}: cannot read the checkpoint ({type(exc).__name__}: {str(exc).splitlines()[0][:200]}); "
            "the file is corrupt or was not written by ethiplan"
        ) from None
    if not isinstance(data, dict):
        raise RunFolderError(f"{path}: not an ethiplan checkpoint (expected a dictionary of state dicts)")
    return data


class RunFolder:
    """A run folder being written (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._metrics_fh = None
        self._eval_fh = None

    # -- creating and reopening ---------------------------------------------

    def create(self, spec_source: str, config_yaml: str) -> None:
        """Start a fresh run folder (refuses one that already holds a checkpoint)."""
        if (self.path / CHECKPOINT).exists():
            raise RunFolderError(
                f"{self.path}: already holds a training run; use --resume {self.path} to continue it, "
                "or choose another --out")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunFolderError(f"{self.path}: cannot create the run folder: {exc.strerror or exc}") from None
        atomic_write_bytes(self.path / SPEC, spec_source.encode("utf-8"))
        atomic_write_bytes(self.path / CONFIG, config_yaml.encode("utf-8"))
        atomic_write_bytes(self.path / METRICS, (",".join(METRIC_FIELDS) + "\n").encode())
        atomic_write_bytes(self.path / EVAL, (",".join(EVAL_FIELDS) + "\n").encode())

    def read_spec_source(self) -> str:
        try:
            return (self.path / SPEC).read_text(encoding="utf-8")
        except OSError:
            raise RunFolderError(f"{self.path}: no {SPEC} (is this an `ethiplan train` run folder?)") from None

    def read_config(self) -> dict:
        import yaml

        try:
            data = yaml.safe_load((self.path / CONFIG).read_text(encoding="utf-8"))
        except OSError:
            raise RunFolderError(f"{self.path}: no {CONFIG} (is this an `ethiplan train` run folder?)") from None
        except yaml.YAMLError as exc:
            raise RunFolderError(f"{self.path / CONFIG}: corrupt ({exc})") from None
        if not isinstance(data, dict):
            raise RunFolderError(f"{self.path / CONFIG}: corrupt (expected a mapping of options)")
        return data

    def load_checkpoint(self) -> dict:
        state = torch_load(self.path / CHECKPOINT)
        for key in ("net", "target", "optimizer", "counters"):
            if key not in state:
                raise RunFolderError(f"{self.path / CHECKPOINT}: not an ethiplan checkpoint (no '{key}')")
        return state

    def truncate_metrics(self, episodes: int, env_steps: int) -> None:
        """Drop the rows written after the checkpoint (their episodes are replayed on resume)."""
        for name, key, limit in ((METRICS, "episode", episodes), (EVAL, "env_steps", env_steps)):
            path = self.path / name
            if not path.exists():
                continue
            lines = path.read_text().splitlines(keepends=True)
            if not lines:
                continue
            header = lines[0].strip().split(",")
            col = header.index(key) if key in header else 0
            keep = [lines[0]]
            for line in lines[1:]:
                cells = line.strip().split(",")
                try:
                    if len(cells) == len(header) and float(cells[col]) <= limit:
                        keep.append(line)
                except ValueError:
                    continue
            atomic_write_bytes(path, "".join(keep).encode())

    # -- writing during a run -------------------------------------------------

    def _append(self, attr: str, name: str, fields, rows: list[dict]) -> None:
        fh = getattr(self, attr)
        if fh is None:
            fh = open(self.path / name, "a", newline="")
            setattr(self, attr, fh)
        writer = csv.DictWriter(fh, fieldnames=list(fields), extrasaction="ignore")
        writer.writerows(rows)

    def append_metrics(self, rows: list[dict]) -> None:
        self._append("_metrics_fh", METRICS, METRIC_FIELDS, rows)

    def append_eval(self, row: dict) -> None:
        self._append("_eval_fh", EVAL, EVAL_FIELDS, [row])
        self._eval_fh.flush()

    def flush(self) -> None:
        for fh in (self._metrics_fh, self._eval_fh):
            if fh is not None:
                fh.flush()
                os.fsync(fh.fileno())

    def save(self, trainer) -> None:
        """Write ``checkpoint.pt`` atomically (metrics flushed first, so they cover it)."""
        self.flush()
        torch_save_atomic(trainer.state_dict(with_replay=True), self.path / CHECKPOINT)

    def save_policy(self, trainer) -> None:
        torch_save_atomic(trainer.policy_state(), self.path / POLICY)

    def close(self) -> None:
        self.flush()
        for attr in ("_metrics_fh", "_eval_fh"):
            fh = getattr(self, attr)
            if fh is not None:
                fh.close()
                setattr(self, attr, None)


def load_policy(path: str | Path):
    """``(network, shape)`` of a run folder's ``policy.pt`` (for ``ethiplan eval``/``render``).

    Raises:
        RunFolderError: missing or corrupt file.
    """
    from ethiplan.agent.network import NetworkShape, QNetwork

    folder = Path(path)
    file = folder / POLICY if folder.is_dir() else folder
    state = torch_load(file)
    try:
        shape = NetworkShape(**state["shape"])
        net = QNetwork(shape)
        net.load_state_dict(state["net"])
    except (KeyError, TypeError, RuntimeError) as exc:
        raise RunFolderError(f"{file}: not an ethiplan policy ({type(exc).__name__}: {exc})") from None
    net.eval()
    return net, shape


def policy_selection(path: str | Path) -> dict | None:
    """The ``eval.csv`` row of the evaluation that selected a run folder's ``policy.pt`` (None if unknown)."""
    folder = Path(path)
    state = torch_load(folder / POLICY if folder.is_dir() else folder)
    row = state.get("evaluation")
    return dict(row) if isinstance(row, dict) else None
