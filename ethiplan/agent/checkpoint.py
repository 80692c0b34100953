"""The run folder of ``ethiplan train``: the manifest, the lock, atomic files, metrics, resume.

A run folder holds:

* ``run.json``: the manifest, written first (:func:`new_manifest`): the
  format, the ethiplan version, the SHA-256 and the text of the spec trained
  on, the SHA-256 of ``config.yaml``, the file set (:data:`FILES`), and the
  step count of the last checkpoint. "Is this a run folder, is it ethiplan's,
  does its spec still match" are answered from it;
* ``.lock``: the writer's lock (:class:`RunLock`, an ``fcntl.flock``; the
  file holds the writer's PID). The OS releases it when the writer exits, a
  SIGKILL included, so it never goes stale; readers never take it;
* ``spec.eth``: a copy of the spec the run trains on (none for a run on a
  wrapped Gymnasium env, :func:`ethiplan.train_env`: ``run.json`` describes
  the env instead);
* ``config.yaml``: every resolved option, plus the ethiplan and torch versions;
* ``metrics.csv``: one row per finished training episode (:data:`METRIC_FIELDS`);
* ``eval.csv``: one row per greedy evaluation (:data:`EVAL_FIELDS`);
* ``checkpoint.pt``: state dicts only (networks, optimiser, replay memory,
  RNG state, counters);
* ``policy.pt``: the weights of the best greedy policy and the network shape;
* ``shield.npz`` (with ``--shield``) and ``learning-curve.png`` (``ethiplan plot``).

Every file but the two CSV logs is written whole to a temporary file
(``.NAME.tmp-PID``) and renamed into place (``os.replace``), so a reader or a
resume never sees half a file; the logs are appended, flushed and fsynced
before each checkpoint, so every row a checkpoint counts is on disk before it
is. Temporary files left by a killed writer are removed on the next open
(:meth:`RunFolder.clean_temp_files`). ``.pt`` files are loaded with
``torch.load(weights_only=True)``: a file that holds code is refused, never
run. A missing or corrupt file raises :class:`~ethiplan.errors.RunFolderError`
with a clear message; text files are read through :mod:`ethiplan.textio`.
"""

from __future__ import annotations

import csv
import errno
import hashlib
import io
import os
import re
import time
from pathlib import Path

from ethiplan.errors import RunFolderError, RunFolderLockedError
from ethiplan.textio import parse_json, parse_yaml, read_csv, read_text

MANIFEST = "run.json"
LOCK = ".lock"
SPEC = "spec.eth"
CONFIG = "config.yaml"
METRICS = "metrics.csv"
EVAL = "eval.csv"
CHECKPOINT = "checkpoint.pt"
POLICY = "policy.pt"
SHIELD = "shield.npz"  # ethiplan.shield.cache.FILENAME (not imported: the shield pulls in numpy tables)
CURVE = "learning-curve.png"  # ethiplan plot's default picture

TENSORBOARD = "tb"  # ethiplan.agent.tensorboard's event files (a folder)

FILES = (MANIFEST, LOCK, SPEC, CONFIG, METRICS, EVAL, CHECKPOINT, POLICY, SHIELD, CURVE, TENSORBOARD)
"""The files a run folder may hold (``run.json`` lists them); anything else is not the run's."""

MANIFEST_FORMAT = "ethiplan-run/1"
"""The ``format`` of ``run.json``; a manifest of another format is refused."""

METRIC_FIELDS = ("episode", "env", "env_steps", "updates", "seconds", "return", "length",
                 "accepting", "rounds", "violations", "epsilon")
"""The columns of ``metrics.csv`` (one row per finished training episode)."""

EVAL_FIELDS = ("env_steps", "updates", "seconds", "seed", "episodes", "steps", "success_rate",
               "satisfaction_rate", "violation_free_rate", "violations", "mean_return", "mean_discounted_return",
               "mean_cycle_length", "optimal_cycle_length", "best")
"""The columns of ``eval.csv`` (one row per greedy evaluation, confirmation or audit; ``best`` marks
the rows whose policy became the saved ``policy.pt``, the last such row is the one saved)."""

# Temporary files of the atomic writes: ours (.NAME.tmp-PID) and tempfile.mkstemp's (.NAME.XXXXXXXX.tmp,
# the shield cache's).
_TMP_PID = re.compile(r"^\.(?P<name>.+)\.tmp-(?P<pid>\d+)$")
_TMP_MKSTEMP = re.compile(r"^\.(?P<name>.+)\.[A-Za-z0-9_]{6,}\.tmp$")
# A mkstemp file carries no PID; one this old belongs to no write in progress (a shield is written in seconds).
_STALE_SECONDS = 600.0


def sha256_text(text: str) -> str:
    """The SHA-256 of ``text`` encoded as UTF-8 (the manifest's content hashes)."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _first_line(exc: BaseException) -> str:
    # torch's messages can be empty (EOFError on a 0-byte file) or long; never quote its advice
    # to set weights_only=False, which would run the file's code.
    lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
    text = lines[0][:200] if lines else "no detail"
    return "the file is not a torch checkpoint" if "weights_only" in text else text


def is_temp(name: str) -> bool:
    """Whether ``name`` is a temporary file of an atomic write (``.NAME.tmp-PID`` or mkstemp's)."""
    return bool(_TMP_PID.match(name) or _TMP_MKSTEMP.match(name))


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return pid > 0  # another user's process (or a nonsense number: treat as gone)
    return True


def _fsync_dir(path: Path) -> None:
    # The rename itself is durable only once the folder's entry is on disk.
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``.

    The temporary file (``.NAME.tmp-PID``) is removed if the write is
    interrupted (an error, a Ctrl-C); a SIGKILL leaves it for
    :meth:`RunFolder.clean_temp_files`.

    Raises:
        RunFolderError: the file cannot be written (no space, no permission).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise RunFolderError(f"{path}: cannot write: {exc.strerror or exc}") from None
        raise
    _fsync_dir(path.parent)


def torch_save_atomic(obj, path: Path) -> None:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def torch_load(path: Path) -> dict:
    """A ``.pt`` file of a run folder, loaded safely (``weights_only=True``: code in it is refused, never run).

    Raises:
        RunFolderError: the file is missing, empty, truncated, holds objects other than
            tensors and plain values, or is not a dictionary.
    """
    import pickle
    import warnings

    import torch

    path = Path(path)
    if not path.is_file():
        raise RunFolderError(f"{path}: no such file (is this an `ethiplan train` run folder?)")
    if path.stat().st_size == 0:
        raise RunFolderError(f"{path}: empty (0 bytes): the file is corrupt; ethiplan never leaves one "
                             "half-written, so it was damaged or replaced after it was written")
    _check_zip(path)
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols of files it did not write
            warnings.simplefilter("ignore")
            data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        # torch's weights-only unpickler names the global it refused ("unsupported GLOBAL posix.system").
        if "global" in str(exc).lower():
            raise RunFolderError(
                f"{path}: refused: the file holds objects other than tensors and plain values, and ethiplan "
                "loads checkpoints without running code; it was not written by ethiplan (or was tampered with)"
            ) from None
        raise RunFolderError(f"{path}: cannot read the checkpoint (UnpicklingError: not a valid torch file); "
                             "the file is corrupt or was not written by ethiplan") from None
    except Exception as exc:  # torch raises many types for a damaged file
        raise RunFolderError(
            f"{path}: cannot read the checkpoint ({type(exc).__name__}: {_first_line(exc)}); "
            "the file is corrupt or was not written by ethiplan"
        ) from None
    if not isinstance(data, dict):
        raise RunFolderError(f"{path}: not an ethiplan checkpoint (expected a dictionary of state dicts)")
    return data


def _check_zip(path: Path) -> None:
    """Check the CRC-32 of every member of a torch zip file (torch.load does not: a flipped byte would load).

    A file that is not a zip archive is left to ``torch.load``.
    """
    import zipfile

    try:
        if not zipfile.is_zipfile(path):
            return
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError, NotImplementedError) as exc:
        raise RunFolderError(f"{path}: cannot read the checkpoint (corrupt archive: {_first_line(exc)}); the file "
                             "is damaged or was not written by ethiplan") from None
    if bad is not None:
        raise RunFolderError(f"{path}: corrupt: its part {bad[:80]!r} fails its CRC-32 check (the file was damaged "
                             "after it was written)")


def new_manifest(spec_source: str, config_yaml: str, env: dict | None = None,
                 spec_model: str | None = None) -> dict:
    """The ``run.json`` of a fresh run folder (no checkpoint yet).

    ``env``: the description of the wrapped env a :func:`ethiplan.train_env` run
    trains on (its ``spec`` is then empty). ``spec_model``: the spec with every
    setting of its model written out, defaults too (``dumps(spec, explicit=True)``),
    so a resume trains on the same model after a default changed.
    """
    from ethiplan.version import __version__

    manifest = {
        "format": MANIFEST_FORMAT,
        "ethiplan_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "spec_sha256": sha256_text(spec_source),
        "config_sha256": sha256_text(config_yaml),
        "files": list(FILES),
        "checkpoint": None,
        "spec": spec_source,
    }
    if env is not None:
        manifest["env"] = env
    if spec_model is not None:
        manifest["spec_model"] = spec_model
    return manifest


def check_manifest(data, where: Path) -> dict:
    """``data`` (parsed ``run.json``) if it is a manifest of this format.

    Raises:
        RunFolderError: another format or a missing field.
    """
    if not isinstance(data, dict) or "format" not in data:
        raise RunFolderError(f"{where}: not an ethiplan run manifest (expected a JSON object with a 'format')")
    if data["format"] != MANIFEST_FORMAT:
        raise RunFolderError(f"{where}: unknown run-folder format {str(data['format'])[:80]!r} "
                             f"(this ethiplan reads {MANIFEST_FORMAT!r})")
    kinds = {"ethiplan_version": str, "spec_sha256": str, "config_sha256": str, "files": list, "spec": str}
    for key, kind in kinds.items():
        if not isinstance(data.get(key), kind):
            raise RunFolderError(f"{where}: corrupt (its '{key}' is missing or not a {kind.__name__})")
    ckpt = data.get("checkpoint")
    if ckpt is not None and not isinstance(ckpt, dict):
        raise RunFolderError(f"{where}: corrupt (its 'checkpoint' is not an object)")
    if "env" in data and not isinstance(data["env"], dict):
        raise RunFolderError(f"{where}: corrupt (its 'env' is not an object)")
    if "spec_model" in data and not isinstance(data["spec_model"], str):
        raise RunFolderError(f"{where}: corrupt (its 'spec_model' is not a str)")
    if "resumes" in data and not (isinstance(data["resumes"], list)
                                  and all(isinstance(x, dict) for x in data["resumes"])):
        raise RunFolderError(f"{where}: corrupt (its 'resumes' is not a list of objects)")
    return data


class RunLock:
    """The exclusive writer's lock of a run folder: ``fcntl.flock`` on ``DIR/.lock``.

    The lock belongs to the open file, so the OS drops it when the process
    ends however it ends (a SIGKILL too): it never goes stale, and nothing
    removes the file. The holder writes its PID into it, for the error a
    second writer gets.
    """

    def __init__(self, folder: Path) -> None:
        self.path = Path(folder) / LOCK
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> None:
        """Take the lock without waiting.

        Raises:
            RunFolderLockedError: another process holds it (the message names its PID).
            RunFolderError: the lock file cannot be created.
        """
        import fcntl

        if self._fd is not None:
            return
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise RunFolderError(f"{self.path}: cannot create the run folder's lock: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _read_pid(fd)
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise RunFolderError(f"{self.path}: cannot lock the run folder: {exc.strerror or exc}") from None
            who = f"process {holder}" if holder is not None else "another process"
            raise RunFolderLockedError(
                f"{self.path.parent}: {who} is writing this run folder (it holds {self.path}); two runs in one "
                f"folder would mix their files. Wait for it to end (or stop it{f': kill {holder}' if holder else ''}), "
                "or train into another folder (--out)", holder) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            try:
                os.close(fd)  # closing the only descriptor drops the flock
            except OSError:
                pass

    def __del__(self) -> None:
        self.release()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


class RunFolder:
    """A run folder being written or read (see the module docstring).

    The writer's side: :meth:`create` (a fresh folder) or :meth:`reopen` (a
    resume) take the lock, which :meth:`close` releases.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._metrics_fh = None
        self._eval_fh = None
        self._lock = RunLock(self.path)
        self.manifest: dict | None = None

    # -- the lock -------------------------------------------------------------

    def lock(self) -> None:
        """Take the writer's lock (:class:`RunLock`); raises :class:`~ethiplan.errors.RunFolderLockedError`."""
        self._lock.acquire()

    @property
    def locked(self) -> bool:
        """True while this object holds the writer's lock."""
        return self._lock.held

    # -- creating and reopening ---------------------------------------------

    def _foreign_entries(self) -> tuple[list[str], bool]:
        """The entries of the folder other than the lock and temp files, and whether it holds a run."""
        try:
            names = sorted(e.name for e in os.scandir(self.path))
        except FileNotFoundError:
            return [], False
        except OSError as exc:
            raise RunFolderError(f"{self.path}: cannot read the folder: {exc.strerror or exc}") from None
        names = [n for n in names if n != LOCK and not is_temp(n)]
        return names, MANIFEST in names or CHECKPOINT in names

    def refuse_occupied(self) -> None:
        """Raise unless the folder is missing or empty (a lock file and temp files aside): the check of :meth:`create`."""
        names, is_run = self._foreign_entries()
        if is_run:
            raise RunFolderError(
                f"{self.path}: already holds a training run; use --resume {self.path} to continue it, "
                "or choose another --out")
        if names:
            shown = ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")
            raise RunFolderError(
                f"{self.path}: not empty, and not an ethiplan run folder (it holds {shown}); ethiplan never "
                "overwrites files it did not write: choose another --out, or empty the folder")

    def create(self, spec_source: str | None, config_yaml: str, *, env: dict | None = None,
               spec_model: str | None = None) -> None:
        """Start a fresh run folder, holding its lock until :meth:`close`.

        The folder must be missing or empty (a lock file and temp files
        aside). ``run.json`` is written first, then ``spec.eth``,
        ``config.yaml`` and the CSV headers. A run on a wrapped env
        (:func:`ethiplan.train_env`) has no spec (``spec_source`` None, no
        ``spec.eth``); ``run.json`` describes the env (``env``) instead.
        ``spec_model``: see :func:`new_manifest`.

        Raises:
            RunFolderError: the folder holds a run or other files, cannot be created, or is locked.
        """
        if self.path.exists() and not self.path.is_dir():
            raise RunFolderError(f"{self.path}: is a file, not a folder; choose another --out")
        self.refuse_occupied()  # before the lock file is made: a user's folder is left untouched
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunFolderError(f"{self.path}: cannot create the run folder: {exc.strerror or exc}") from None
        self.lock()
        try:
            self.clean_temp_files()
            self.refuse_occupied()  # again under the lock: another writer may have just started here
            manifest = new_manifest(spec_source or "", config_yaml, env, spec_model)
            self.write_manifest(manifest)
            if spec_source is not None:
                atomic_write_bytes(self.path / SPEC, spec_source.encode("utf-8"))
            atomic_write_bytes(self.path / CONFIG, config_yaml.encode("utf-8"))
            atomic_write_bytes(self.path / METRICS, (",".join(METRIC_FIELDS) + "\n").encode())
            atomic_write_bytes(self.path / EVAL, (",".join(EVAL_FIELDS) + "\n").encode())
        except BaseException:
            self._lock.release()
            raise

    def reopen(self) -> None:
        """Take the lock of an existing folder to continue writing it (a resume), and clean its temp files.

        Raises:
            RunFolderError: no such folder, or it is locked by another process.
        """
        if not self.path.is_dir():
            raise RunFolderError(f"{self.path}: no such run folder (train one with "
                                 f"`ethiplan train SPEC --out {self.path}`)")
        self.lock()
        try:
            self.clean_temp_files()
        except BaseException:
            self._lock.release()
            raise

    def clean_temp_files(self) -> list[str]:
        """Remove the temp files of atomic writes whose writer is gone; returns their names.

        A ``.NAME.tmp-PID`` file goes when process PID no longer runs; a
        ``tempfile`` one (no PID) when it is older than ten minutes. Safe
        without the lock: a live writer's file is never touched.
        """
        removed = []
        try:
            entries = list(os.scandir(self.path))
        except OSError:
            return removed
        now = time.time()
        for entry in entries:
            m = _TMP_PID.match(entry.name)
            try:
                if m is not None:
                    stale = not _pid_alive(int(m.group("pid")))
                elif _TMP_MKSTEMP.match(entry.name):
                    stale = now - entry.stat().st_mtime > _STALE_SECONDS
                else:
                    continue
                if stale and entry.is_file(follow_symlinks=False):
                    os.unlink(entry.path)
                    removed.append(entry.name)
            except OSError:
                continue  # another process removed or replaced it meanwhile
        return removed

    # -- the manifest ---------------------------------------------------------

    def read_manifest(self) -> dict | None:
        """``run.json``, checked (:func:`check_manifest`); None if the folder has none (a run of an older ethiplan).

        Raises:
            RunFolderError: the file is unreadable, not JSON or not a manifest.
        """
        path = self.path / MANIFEST
        if not path.exists():
            return None
        data = check_manifest(parse_json(read_text(path, RunFolderError, what="run manifest"), path,
                                         RunFolderError), path)
        self.manifest = data
        return data

    def write_manifest(self, manifest: dict) -> None:
        import json

        atomic_write_bytes(self.path / MANIFEST, (json.dumps(manifest, indent=2) + "\n").encode("utf-8"))
        self.manifest = manifest

    # -- reading --------------------------------------------------------------

    def read_spec_source(self) -> str:
        path = self.path / SPEC
        if not path.exists():
            raise RunFolderError(f"{self.path}: no {SPEC} (is this an `ethiplan train` run folder?)")
        return read_text(path, RunFolderError, what="spec file")

    def read_config_text(self) -> str:
        path = self.path / CONFIG
        if not path.exists():
            raise RunFolderError(f"{self.path}: no {CONFIG} (is this an `ethiplan train` run folder?)")
        return read_text(path, RunFolderError, what="config file")

    def read_config(self, text: str | None = None) -> dict:
        """``config.yaml`` as a mapping (not yet validated: :func:`ethiplan.runs.run_config` does that)."""
        path = self.path / CONFIG
        data = parse_yaml(self.read_config_text() if text is None else text, path, RunFolderError)
        if not isinstance(data, dict):
            raise RunFolderError(f"{path}: corrupt (expected a mapping of options)")
        return data

    def load_checkpoint(self) -> dict:
        state = torch_load(self.path / CHECKPOINT)
        for key in ("net", "target", "optimizer", "counters"):
            if key not in state:
                raise RunFolderError(f"{self.path / CHECKPOINT}: not an ethiplan checkpoint (no '{key}')")
        if not isinstance(state["counters"], dict):
            raise RunFolderError(f"{self.path / CHECKPOINT}: not an ethiplan checkpoint (its counters are not a "
                                 "dictionary)")
        return state

    def truncate_metrics(self, episodes: int, env_steps: int, evaluations: int | None = None) -> None:
        """Drop the log rows written after the checkpoint (their episodes are replayed on resume).

        Every row the checkpoint counts was on disk before the checkpoint was
        (:meth:`save`), so ``metrics.csv`` must hold exactly ``episodes`` of
        them (and ``eval.csv`` ``evaluations``, when given); fewer means the
        file was damaged, not cut by a crash.

        Raises:
            RunFolderError: a log is unreadable, has another header, a bad row, or lost rows.
        """
        for name, fields, key, limit, count, noun in (
                (METRICS, METRIC_FIELDS, "episode", episodes, episodes, "episodes"),
                (EVAL, EVAL_FIELDS, "env_steps", env_steps, evaluations, "evaluations")):
            path = self.path / name
            if not path.exists():
                raise RunFolderError(f"{path}: no such file (a run folder always has one)")
            table = read_csv(path, RunFolderError, header=fields, what="log")
            keep = []
            for row, line in zip(table.rows, table.lines):
                try:
                    value = float(row[key])
                except ValueError:
                    raise RunFolderError(f"{path}:{line}: corrupt row ({key} is {row[key][:40]!r})") from None
                if value <= limit:
                    keep.append(row)
            if count is not None and len(keep) != count:
                raise RunFolderError(
                    f"{path}: holds {len(keep)} rows up to the checkpoint, which counts {count} {noun}; rows were "
                    f"{'lost' if len(keep) < count else 'repeated'} (the file was damaged after it was written: a "
                    "crash cannot do that), so the run cannot be continued faithfully; train into another folder")
            buf = io.StringIO()
            writer = csv.DictWriter(buf, fieldnames=list(fields), lineterminator="\n")
            writer.writeheader()
            writer.writerows(keep)
            atomic_write_bytes(path, buf.getvalue().encode())

    # -- writing during a run -------------------------------------------------

    def _append(self, attr: str, name: str, fields, rows: list[dict]) -> None:
        fh = getattr(self, attr)
        if fh is None:
            try:
                fh = open(self.path / name, "a", newline="", encoding="utf-8")
            except OSError as exc:
                raise RunFolderError(f"{self.path / name}: cannot write: {exc.strerror or exc}") from None
            setattr(self, attr, fh)
        writer = csv.DictWriter(fh, fieldnames=list(fields), extrasaction="ignore", lineterminator="\n")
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
        """Write ``checkpoint.pt`` atomically (the logs flushed first, so they cover it), then note it in ``run.json``."""
        self.flush()
        torch_save_atomic(trainer.state_dict(with_replay=True), self.path / CHECKPOINT)
        if self.manifest is not None:
            self.write_manifest({**self.manifest, "checkpoint": {
                "env_steps": int(trainer.env_steps), "episodes": int(trainer.episodes),
                "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}})

    def save_policy(self, trainer) -> None:
        torch_save_atomic(trainer.policy_state(), self.path / POLICY)

    def close(self) -> None:
        """Flush and close the logs, and release the lock."""
        try:
            self.flush()
            for attr in ("_metrics_fh", "_eval_fh"):
                fh = getattr(self, attr)
                if fh is not None:
                    fh.close()
                    setattr(self, attr, None)
        finally:
            self._lock.release()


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
    except (KeyError, TypeError, RuntimeError, ValueError, AttributeError, IndexError, MemoryError,
            OverflowError) as exc:
        raise RunFolderError(f"{file}: not an ethiplan policy ({type(exc).__name__}: {_first_line(exc)})") from None
    net.eval()
    return net, shape


def policy_selection(path: str | Path) -> dict | None:
    """The ``eval.csv`` row of the evaluation that selected a run folder's ``policy.pt`` (None if unknown)."""
    folder = Path(path)
    file = folder / POLICY if folder.is_dir() else folder
    row = torch_load(file).get("evaluation")
    if row is None:
        return None
    numbers = ("env_steps", "seed", "success_rate", "satisfaction_rate", "violations")
    if not isinstance(row, dict) or any(isinstance(row.get(k), bool) or not isinstance(row.get(k), (int, float))
                                        for k in numbers):
        raise RunFolderError(f"{file}: corrupt (its record of the evaluation that selected it is not an "
                             f"{EVAL} row)")
    return dict(row)
