"""Run folders as the commands use them: open one to read, create or resume one to train, set up its shield.

* :func:`open_run`: a finished (or running) folder for the readers
  (``ethiplan eval``, ``render --run``, the reproduction), checked against
  the spec the user names;
* :func:`create_run` and :func:`resume_run`: the writer side, for
  ``ethiplan train`` (a fresh folder, or one continued from its checkpoint);
* :func:`setup_shield`: the belief-support shield of a compiled spec, reused
  from the folder's ``shield.npz`` when it fits.

"Same spec" has one meaning everywhere:
:func:`ethiplan.spec.compare.spec_differences`. The files themselves are owned
by :class:`ethiplan.agent.checkpoint.RunFolder`. torch is imported only when a
policy is loaded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from ethiplan.agent.checkpoint import CONFIG, POLICY, SPEC, RunFolder
from ethiplan.compile import Compiled, compile_spec
from ethiplan.errors import RunFolderError, SpecError
from ethiplan.spec.compare import spec_differences
from ethiplan.spec.model import Spec
from ethiplan.spec.options import DEFAULTS, TrainingOptions, check_values, resolve, to_yaml


def _read_spec(folder: RunFolder) -> Spec:
    from ethiplan.spec import parse_spec

    source = folder.read_spec_source()
    try:
        return parse_spec(source, str(folder.path / SPEC))
    except SpecError as err:
        raise RunFolderError(f"{folder.path / SPEC}: corrupt, it does not parse:\n{err}") from None


def _int_option(config: dict, key: str, default: int, where: Path) -> int:
    value = config.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise RunFolderError(f"{where}: corrupt ({key} must be a positive integer, got {value!r})")
    return value


def _differ_message(path: Path, given: Spec, differ: list[str], advice: str) -> str:
    return (f"{path}: the run was trained on another spec than {given.path} "
            f"(its {SPEC} differs in: {', '.join(differ)}); {advice}")


@dataclass(frozen=True)
class RunHandle:
    """A run folder opened for reading (see :func:`open_run`).

    Attributes:
        path: the folder.
        folder: its files (:class:`~ethiplan.agent.checkpoint.RunFolder`).
        spec: the spec to evaluate in: the one the caller named, else the run's own.
        trained_spec: the run's ``spec.eth``.
        config: ``config.yaml`` as written by the run.
        obs_history, label_history: the network's history lengths p and k.
        gamma: the run's discount.
    """

    path: Path
    folder: RunFolder
    spec: Spec
    trained_spec: Spec
    config: dict
    obs_history: int
    label_history: int
    gamma: float

    @cached_property
    def compiled(self) -> Compiled:
        """:func:`~ethiplan.compile.compile_spec` of :attr:`spec`."""
        return compile_spec(self.spec)

    @cached_property
    def _policy(self) -> tuple[Any, Any]:
        from ethiplan.agent.checkpoint import load_policy

        net, shape = load_policy(self.path / POLICY)
        product = self.compiled.product
        expected = {"num_cells": product.num_cells, "num_actions": product.num_actions,
                    "num_label_bits": len(self.spec.label_names), "obs_history": self.obs_history,
                    "label_history": self.label_history}
        wrong = [f"{k} {getattr(shape, k)} (the spec needs {v})" for k, v in expected.items()
                 if getattr(shape, k) != v]
        if wrong:
            raise RunFolderError(f"{self.path / POLICY}: the network does not fit the spec: " + ", ".join(wrong))
        return net, shape

    @property
    def net(self):
        """The best greedy policy's network (``policy.pt``, on the CPU, in eval mode)."""
        return self._policy[0]

    @property
    def shape(self):
        """The :class:`~ethiplan.agent.network.NetworkShape` of :attr:`net`."""
        return self._policy[1]

    @cached_property
    def selected(self) -> dict | None:
        """The ``eval.csv`` row of the training evaluation that selected ``policy.pt`` (None if unknown)."""
        from ethiplan.agent.checkpoint import policy_selection

        return policy_selection(self.path / POLICY)


def open_run(path: str | Path, spec: Spec | None = None) -> RunHandle:
    """Open the run folder ``path`` for reading.

    With ``spec``, the run's ``spec.eth`` must describe the same model
    (:func:`~ethiplan.spec.compare.spec_differences`) and its policy must fit
    the spec's product; both are checked here, so a mismatch is reported
    before any work. Without ``spec``, the run's own spec is used and the
    policy is loaded on first use.

    Raises:
        RunFolderError: the folder or one of its files is missing or corrupt,
            it was trained on another model than ``spec``, or its network does
            not fit the spec's product.
    """
    path = Path(path)
    if not path.is_dir():
        raise RunFolderError(f"{path}: no such run folder (train one with `ethiplan train SPEC --out {path}`)")
    folder = RunFolder(path)
    trained = _read_spec(folder)
    if spec is not None:
        differ = spec_differences(trained, spec)
        if differ:
            raise RunFolderError(_differ_message(path, spec, differ, f"evaluate it with {path / SPEC}, or train on "
                                                                     "this spec"))
    used = spec if spec is not None else trained
    config = folder.read_config()
    where = path / CONFIG
    obs_history = _int_option(config, "obs_history", DEFAULTS.obs_history, where)
    label_history = _int_option(config, "label_history", DEFAULTS.label_history, where)
    gamma = config.get("gamma", used.training.get("gamma", DEFAULTS.gamma))
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0 < gamma <= 1:
        raise RunFolderError(f"{where}: corrupt (gamma must lie in (0, 1], got {gamma!r})")
    handle = RunHandle(path, folder, used, trained, config, obs_history, label_history, float(gamma))
    if spec is not None:
        handle.shape  # noqa: B018 -- a policy that does not fit is an error of opening, not of a later step
    return handle


def create_run(path: str | Path, compiled: Compiled, options: TrainingOptions, *,
               extra: dict[str, Any] | None = None, shield=None) -> RunFolder:
    """A fresh run folder for training ``compiled.spec`` with ``options``.

    Writes ``spec.eth``, ``config.yaml`` (every option, then ``extra``:
    versions, the spec's path), the CSV headers, and ``shield.npz`` when a
    ``shield`` is given.

    Raises:
        RunFolderError: the folder already holds a run (its checkpoint), or cannot be created.
    """
    folder = RunFolder(path)
    folder.create(compiled.spec.source, to_yaml(options, extra))
    if shield is not None:
        from ethiplan.shield.cache import FILENAME, save_shield

        save_shield(shield, folder.path / FILENAME)
    return folder


@dataclass(frozen=True)
class ResumedRun:
    """A run folder reopened to continue training (see :func:`resume_run`)."""

    folder: RunFolder
    compiled: Compiled
    options: TrainingOptions

    def restore(self, trainer) -> None:
        """Load the checkpoint into ``trainer`` and drop the metric rows written after it.

        Raises:
            RunFolderError: the checkpoint is missing, corrupt or does not fit ``trainer``.
        """
        state = self.folder.load_checkpoint()
        try:
            trainer.load_state_dict(state)
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise RunFolderError(f"{self.folder.path}/checkpoint.pt: does not match this run ({type(exc).__name__}: "
                                 f"{str(exc).splitlines()[0][:200]})") from None
        self.folder.truncate_metrics(trainer.episodes, trainer.env_steps)


def resume_run(path: str | Path, spec: Spec | None = None, yaml_options: dict | None = None,
               overrides: dict | None = None) -> ResumedRun:
    """Reopen the run folder ``path`` to continue training it.

    The run trains on its own ``spec.eth``; a ``spec`` given too must describe
    the same model (:func:`~ethiplan.spec.compare.spec_differences`; its
    ``training`` section is not used: the run's options are its
    ``config.yaml``). The options: the saved ``config.yaml``, then
    ``yaml_options``, then ``overrides`` (:func:`ethiplan.spec.options.resolve`).

    Raises:
        RunFolderError: no run folder, a corrupt file, or another model than ``spec``.
        ConfigError: an invalid option.
    """
    path = Path(path)
    folder = RunFolder(path)
    trained = _read_spec(folder)  # a missing folder: "no spec.eth (is this a run folder?)"
    if spec is not None:
        differ = spec_differences(trained, spec)
        if differ:
            raise RunFolderError(_differ_message(path, spec, differ, f"continue it without SPEC "
                                                                     f"(`ethiplan train --resume {path}`), or train "
                                                                     "this spec into another folder (--out)"))
    from ethiplan.spec.options import FIELDS

    saved = {k: v for k, v in folder.read_config().items() if k in FIELDS}
    options = resolve(None, check_values(saved, str(path / CONFIG)) | dict(yaml_options or {}), overrides)
    return ResumedRun(folder, compile_spec(trained), options)


@dataclass(frozen=True)
class ShieldSetup:
    """A shield ready for use: whether it came from the cache, and how long it took."""

    shield: Any
    reused: bool
    seconds: float


def setup_shield(compiled: Compiled, options: TrainingOptions | None = None,
                 folder: str | Path | RunFolder | None = None) -> ShieldSetup:
    """The belief-support shield of ``compiled``, reused from ``folder/shield.npz`` when it fits.

    The start sets: the spec's start cells, and with ``options.random_start``
    the random training starts too (``options`` None: the spec's start only,
    as an evaluation starts). ``folder`` is the cache when it is an existing
    directory; a fresh shield is written there (:func:`ethiplan.shield.load_or_build`).

    Raises:
        ShieldError: what :func:`ethiplan.shield.build_shield` raises.
    """
    from ethiplan.shield import default_start_sets, load_or_build

    where = folder.path if isinstance(folder, RunFolder) else (Path(folder) if folder is not None else None)
    cache = where if where is not None and where.is_dir() else None
    random_start = bool(options.random_start) if options is not None else False
    t0 = time.perf_counter()
    shield, reused = load_or_build(compiled.product, default_start_sets(compiled.product, random_start), cache)
    return ShieldSetup(shield, reused, time.perf_counter() - t0)
