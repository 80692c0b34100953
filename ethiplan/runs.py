"""Run folders as the commands use them: open one to read, create or resume one to train, set up its shield.

* :func:`open_run`: a finished (or running) folder for the readers
  (``ethiplan eval``, ``render --run``, the reproduction), checked against
  the spec the user names;
* :func:`create_run` and :func:`resume_run`: the writer side, for
  ``ethiplan train`` (a fresh folder, or one continued from its checkpoint);
  both hold the folder's lock until the folder is closed, so a second writer
  is refused with the first one's PID;
* :func:`setup_shield`: the belief-support shield of a compiled spec, reused
  from the folder's ``shield.npz`` when it fits.

"Is this a run folder, and does its spec still match" is answered from the
manifest ``run.json`` (:func:`trained_spec`, :func:`run_config`). "Same spec"
has one meaning everywhere: :func:`ethiplan.spec.compare.spec_differences`.
The files themselves are owned by :class:`ethiplan.agent.checkpoint.RunFolder`.
torch is imported only when a policy is loaded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from ethiplan.agent.checkpoint import CHECKPOINT, CONFIG, MANIFEST, POLICY, SPEC, RunFolder, sha256_text
from ethiplan.compile import Compiled, compile_spec
from ethiplan.errors import ConfigError, RunFolderError, SpecError
from ethiplan.spec.compare import spec_differences
from ethiplan.spec.dump import dumps
from ethiplan.spec.model import FORMER_REWARDS, Spec
from ethiplan.spec.options import DEFAULTS, FORMER_DEFAULTS, TrainingOptions, check_values, resolve, to_yaml

RUN_INFO_KEYS = ("ethiplan_version", "torch_version", "spec")
"""The entries of ``config.yaml`` that are not options: what the run was made with (``create_run``'s ``extra``)."""


def _parse(source: str, where: str) -> Spec:
    from ethiplan.spec import parse_spec

    try:
        return parse_spec(source, where)
    except SpecError as err:
        raise RunFolderError(f"{where}: corrupt, it does not parse:\n{err}") from None


def trained_spec(folder: RunFolder, manifest: dict | None) -> Spec:
    """The run's ``spec.eth``, checked against the spec ``run.json`` records.

    A ``spec.eth`` whose model differs from the recorded one
    (:func:`~ethiplan.spec.compare.spec_differences`) was edited after the
    run started: the run's networks belong to the recorded one, so the folder
    is refused, naming the sections that differ. An edit of the name, the
    comments or the training section (the options are in ``config.yaml``)
    changes no model and is accepted. Without a manifest (a run of an older
    ethiplan) ``spec.eth`` is taken as it is.

    Raises:
        RunFolderError: ``spec.eth`` is missing, unreadable, does not parse, or was edited.
    """
    source = folder.read_spec_source()
    where = folder.path / SPEC
    spec = _parse(source, str(where))
    if manifest is not None and sha256_text(source) != manifest["spec_sha256"]:
        recorded = _parse(manifest["spec"], f"{folder.path / MANIFEST} (its spec)")
        if sha256_text(manifest["spec"]) != manifest["spec_sha256"]:
            raise RunFolderError(f"{folder.path / MANIFEST}: corrupt (its spec does not match its spec_sha256)")
        differ = spec_differences(recorded, spec)
        if differ:
            raise RunFolderError(
                f"{where}: edited after the run started: it differs from the spec the run was trained on "
                f"(recorded in {MANIFEST}) in: {', '.join(differ)}. The networks belong to the recorded spec: "
                f"restore {SPEC} (the recorded text is the 'spec' entry of {folder.path / MANIFEST}), or train "
                "the edited spec into another folder (--out)")
    return spec


def _rewards_given(source: str) -> set[str]:
    from ethiplan.spec.parse import parse_sections

    return {key.value for section in parse_sections(source) if section.kind == "rewards" for key, _ in section.value}


def model_as_trained(spec: Spec, manifest: dict | None, where: Path) -> tuple[Spec, str | None]:
    """``spec`` (the run's ``spec.eth`` as parsed today) with the model the run trained on, and a note when they differ.

    A spec leaves some settings to their defaults (``rewards { frontier }``);
    when such a default changed since the run started, today's parse is
    another model than the one the checkpoint's networks and replay belong to.
    ``run.json`` records that model (``spec_model``: every setting written
    out); a folder made before the record existed gets the former defaults
    it was created under (:data:`~ethiplan.spec.model.FORMER_REWARDS`, by its
    ``created`` time; a folder without ``run.json`` predates them all). The
    note names what differs from today's defaults.
    """
    from dataclasses import replace

    if manifest is not None and "spec_model" in manifest:
        model = _parse(manifest["spec_model"], f"{where} (its spec_model)")
        differ = spec_differences(model, spec)
        if not differ:
            return spec, None
        trained = replace(spec, **{name: getattr(model, name) for name in differ})
        return trained, (f"{where} records the model the run started with; it differs from its spec as read "
                         f"with today's defaults in: {', '.join(differ)}. The run continues on the recorded one")
    if not spec.hard:  # the frontier setting, the one changed default, only concerns the hard norms' sets
        return spec, None
    given = _rewards_given(spec.source)
    created = "" if manifest is None else str(manifest.get("created", ""))
    former = {key: value for key, (value, since) in FORMER_REWARDS.items()
              if key not in given and created < since and getattr(spec.rewards, key) != value}
    if not former:
        return spec, None
    settings = ", ".join(f"{key} {value} (today: {getattr(spec.rewards, key)})" for key, value in former.items())
    when = f"created {created}" if created else f"without {MANIFEST}"
    return (replace(spec, rewards=replace(spec.rewards, **former)),
            f"the run was made ({when}) before a default of its spec's rewards changed, and its spec "
            f"leaves it out: it continues with the default it started with, {settings}")


def run_config(folder: RunFolder, manifest: dict | None) -> dict[str, Any]:
    """The options of the run's ``config.yaml``, each through the one validator (:func:`~ethiplan.spec.options.check_values`).

    ``config.yaml`` is written once, when the run starts; one whose content
    differs from the hash ``run.json`` records was changed, and is refused
    (new options for a resume are given on the command line or with
    ``--config``). The run information (:data:`RUN_INFO_KEYS`) is left out; an option
    the file lacks whose default changed since gets its former default
    (:data:`~ethiplan.spec.options.FORMER_DEFAULTS`): the run trained with it.

    Raises:
        RunFolderError: the file is missing, unreadable, not a YAML mapping, was changed,
            or holds an unknown or invalid option.
    """
    where = folder.path / CONFIG
    text = folder.read_config_text()
    if manifest is not None and sha256_text(text) != manifest["config_sha256"]:
        raise RunFolderError(
            f"{where}: changed after the run started (its content is not the one {MANIFEST} records); a run's "
            "options are fixed when it starts: give new ones to --resume as flags or with --config")
    data = folder.read_config(text)
    options = {str(k): v for k, v in data.items() if str(k) not in RUN_INFO_KEYS}
    options = {**{k: v for k, v in FORMER_DEFAULTS.items() if k not in options}, **options}
    try:
        return check_values(options, str(where))
    except ConfigError as err:
        raise RunFolderError(f"{err} (the run folder is damaged)") from None


def latest_config(folder: RunFolder, manifest: dict | None) -> dict[str, Any]:
    """The options the run trained with last: :func:`run_config`, then each resumed session's changes
    (``run.json``'s ``resumes``, :func:`record_resume`) in order.

    Raises:
        RunFolderError: as :func:`run_config`, or a ``resumes`` entry holds an unknown or invalid option.
    """
    options = run_config(folder, manifest)
    for entry in (manifest or {}).get("resumes", []):
        try:
            options |= check_values(entry.get("options") or {}, f"{folder.path / MANIFEST} (resumes)")
        except ConfigError as err:
            raise RunFolderError(f"{err} (the run folder is damaged)") from None
    return options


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
        eval_random_steps: random valid actions at the start of each evaluation episode (the run's option).
    """

    path: Path
    folder: RunFolder
    spec: Spec
    trained_spec: Spec
    config: dict
    obs_history: int
    label_history: int
    gamma: float
    eval_random_steps: int = DEFAULTS.eval_random_steps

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
            its ``spec.eth`` or ``config.yaml`` was edited after the run started
            (``run.json``), it was trained on another model than ``spec``, or
            its network does not fit the spec's product.
    """
    path = Path(path)
    if not path.is_dir():
        raise RunFolderError(f"{path}: no such run folder (train one with `ethiplan train SPEC --out {path}`)")
    folder = RunFolder(path)
    folder.clean_temp_files()  # only those of writers that are gone
    manifest = folder.read_manifest()
    trained = trained_spec(folder, manifest)
    if spec is not None:
        differ = spec_differences(trained, spec)
        if differ:
            raise RunFolderError(_differ_message(path, spec, differ, f"evaluate it with {path / SPEC}, or train on "
                                                                     "this spec"))
    used = spec if spec is not None else trained
    config = latest_config(folder, manifest)
    gamma = config.get("gamma", used.training.get("gamma", DEFAULTS.gamma))
    if not 0 < gamma <= 1:
        raise RunFolderError(f"{path / CONFIG}: corrupt (gamma must lie in (0, 1], got {gamma!r})")
    handle = RunHandle(path, folder, used, trained, config, int(config.get("obs_history", DEFAULTS.obs_history)),
                       int(config.get("label_history", DEFAULTS.label_history)), float(gamma),
                       int(config.get("eval_random_steps", DEFAULTS.eval_random_steps)))
    if spec is not None:
        handle.shape  # noqa: B018 -- a policy that does not fit is an error of opening, not of a later step
    return handle


def create_run(path: str | Path, compiled: Compiled, options: TrainingOptions, *,
               extra: dict[str, Any] | None = None, shield=None) -> RunFolder:
    """A fresh run folder for training ``compiled.spec`` with ``options``, locked until its ``close()``.

    Writes ``run.json`` first, then ``spec.eth``, ``config.yaml`` (every
    option, then ``extra``: the run information of :data:`RUN_INFO_KEYS`),
    the CSV headers, and ``shield.npz`` when a ``shield`` is given.

    Raises:
        RunFolderError: the folder already holds a run or files that are not a run's, cannot be
            created, or another process is writing it.
        ValueError: ``extra`` holds a key outside :data:`RUN_INFO_KEYS` (readers would refuse it).
    """
    unknown = sorted(set(extra or {}) - set(RUN_INFO_KEYS))
    if unknown:
        raise ValueError(f"create_run: extra keys {unknown} are not run information ({', '.join(RUN_INFO_KEYS)})")
    from ethiplan.agent.memory import with_label_history

    # config.yaml records the window the run trains with, derived or not.
    options = with_label_history(options, compiled.spec, compiled.product)
    folder = RunFolder(path)
    folder.create(compiled.spec.source, to_yaml(options, extra), spec_model=dumps(compiled.spec, explicit=True))
    if shield is not None:
        from ethiplan.shield.cache import FILENAME, save_shield

        try:
            save_shield(shield, folder.path / FILENAME)
        except BaseException:
            folder.close()
            raise
    return folder


@dataclass(frozen=True)
class ResumedRun:
    """A run folder reopened to continue training (see :func:`resume_run`); it holds the folder's lock.

    Attributes:
        folder: the folder (locked; ``folder.close()`` releases it).
        compiled: the run's own spec, compiled.
        options: the resolved options.
        fresh: True when the run has no checkpoint yet (it was killed before its first):
            :meth:`restore` then starts it from the beginning.
        note: set when the run trains on another model than its spec read with today's
            defaults (:func:`model_as_trained`): what differs.
        changed: ``{option: (old, new)}``, the options this session changes; :meth:`restore`
            records them, so a session that fails before it trains leaves no entry.
    """

    folder: RunFolder
    compiled: Compiled
    options: TrainingOptions
    fresh: bool = False
    note: str | None = None
    changed: dict = field(default_factory=dict)

    def restore(self, trainer) -> None:
        """Load the checkpoint into ``trainer`` and drop the log rows written after it.

        ``policy.pt`` is rewritten from the checkpoint's best policy, so the
        folder's files agree again (a kill may have left a policy selected
        after the checkpoint). A :attr:`fresh` run keeps ``trainer`` as it is
        and empties its logs. Then the session's option changes are recorded
        (:func:`record_resume`): from here on it trains with them.

        Raises:
            RunFolderError: the checkpoint is missing, corrupt or does not fit ``trainer``;
                a log is damaged.
        """
        if self.fresh:
            self.folder.truncate_metrics(0, 0, 0)
            (self.folder.path / POLICY).unlink(missing_ok=True)
        else:
            self._load(trainer)
        record_resume(self.folder, self.changed)

    def _load(self, trainer) -> None:
        state = self.folder.load_checkpoint()
        try:
            trainer.load_state_dict(state)
        except (KeyError, RuntimeError, ValueError, TypeError, AttributeError, IndexError) as exc:
            lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()] or ["no detail"]
            raise RunFolderError(f"{self.folder.path / CHECKPOINT}: does not match this run ({type(exc).__name__}: "
                                 f"{lines[0][:200]})") from None
        self.folder.truncate_metrics(trainer.episodes, trainer.env_steps,
                                     trainer.evals + trainer.redraws + trainer.audits)
        if trainer.best_state is not None or (self.folder.path / POLICY).exists():
            self.folder.save_policy(trainer)


def option_changes(before: TrainingOptions, after: TrainingOptions) -> dict[str, tuple]:
    """``{option: (old, new)}`` for each option ``after`` sets otherwise than ``before``."""
    old, new = before.as_dict(), after.as_dict()
    return {k: (old[k], new[k]) for k in new if new[k] != old[k]}


def record_resume(folder: RunFolder, changed: dict[str, tuple]) -> None:
    """Append the options a resumed session changes (``{option: (old, new)}``) to ``run.json``'s ``resumes``.

    ``config.yaml`` stays as the run started (its hash is the manifest's); each
    ``resumes`` entry gives the env steps it continued from, when, and the
    options it changed against the session before (``config.yaml`` with the
    earlier entries applied, what a resume continues with), so a run trained
    over several sessions can be repeated.
    """
    if changed and folder.manifest is not None:
        entry = {"from_env_steps": (folder.manifest.get("checkpoint") or {}).get("env_steps", 0),
                 "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                 "options": {k: v for k, (_, v) in changed.items()}}
        folder.write_manifest({**folder.manifest, "resumes": [*folder.manifest.get("resumes", []), entry]})


def resume_run(path: str | Path, spec: Spec | None = None, yaml_options: dict | None = None,
               overrides: dict | None = None) -> ResumedRun:
    """Reopen the run folder ``path`` to continue training it; the folder stays locked (``folder.close()``).

    The run trains on its own ``spec.eth``, which must still be the spec
    ``run.json`` records (:func:`trained_spec`); a ``spec`` given too must
    describe the same model (:func:`~ethiplan.spec.compare.spec_differences`;
    its ``training`` section is not used: the run's options are its
    ``config.yaml``). The options: the saved ``config.yaml``, then
    ``yaml_options``, then ``overrides`` (:func:`ethiplan.spec.options.resolve`).
    A folder without ``run.json`` (a run of an older ethiplan) gets one. A
    setting the spec leaves to a default that changed since the run started
    keeps the run's value (:func:`model_as_trained`; :attr:`ResumedRun.note`).

    Raises:
        RunFolderError: no such run folder, another process writing it, a corrupt or edited file,
            or another model than ``spec``.
        ConfigError: an invalid option.
    """
    path = Path(path)
    folder = RunFolder(path)
    folder.reopen()  # the lock first: a second writer is refused before anything is read
    try:
        manifest = folder.read_manifest()
        if manifest is None and not (path / SPEC).exists() and not (path / CHECKPOINT).exists():
            raise RunFolderError(f"{path}: not an ethiplan run folder (no {MANIFEST}, no {SPEC}); "
                                 f"train one with `ethiplan train SPEC --out {path}`")
        trained = trained_spec(folder, manifest)
        if spec is not None:
            differ = spec_differences(trained, spec)
            if differ:
                raise RunFolderError(_differ_message(path, spec, differ, f"continue it without SPEC "
                                                                         f"(`ethiplan train --resume {path}`), or "
                                                                         "train this spec into another folder (--out)"))
        trained, note = model_as_trained(trained, manifest, path / MANIFEST)
        saved = latest_config(folder, manifest)  # a resume continues with the last session's options
        options = resolve(None, saved | dict(yaml_options or {}), overrides)
        has_checkpoint = (path / CHECKPOINT).exists()
        if manifest is None:
            from ethiplan.agent.checkpoint import new_manifest

            adopted = new_manifest(folder.read_spec_source(), folder.read_config_text(),
                                   spec_model=dumps(trained, explicit=True))
            folder.write_manifest({**adopted, "checkpoint": {} if has_checkpoint else None})
            manifest = folder.manifest
        fresh = not has_checkpoint and manifest.get("checkpoint") is None
        if not has_checkpoint and not fresh:
            raise RunFolderError(f"{path / CHECKPOINT}: no such file, although {MANIFEST} records one "
                                 f"(at {manifest['checkpoint'].get('env_steps', '?')} steps): it was removed; "
                                 "the run cannot be continued")
        compiled = compile_spec(trained)
        changed = option_changes(resolve(None, saved), options)  # saved: the last session's options
        if changed:
            words = ", ".join(f"{k} {new!r} (was {old!r})" for k, (old, new) in changed.items())
            note = (f"{note}; " if note else "") + f"this session sets {words}; {MANIFEST} records it"
        return ResumedRun(folder, compiled, options, fresh, note, changed)
    except BaseException:
        folder.close()
        raise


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
