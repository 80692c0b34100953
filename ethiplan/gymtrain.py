"""ethiplan's learner on any wrapped Gymnasium env: :func:`train_env` and :func:`load_env_policy`.

:func:`train_env` trains the recurrent Q-learner of ``ethiplan train``
(:class:`~ethiplan.agent.train.Trainer`, the same networks, replay and
targets) on ``num_envs`` copies of a :class:`~ethiplan.wrappers.NormProduct`
(:func:`~ethiplan.agent.sources.vector_source`), with the periodic greedy
evaluation of :class:`~ethiplan.eval.wrapped.EnvEvalCallback` (its verdicts,
best-policy selection and early stop). It lives above both ``agent`` and
``eval``, as :mod:`ethiplan.pipeline` does for specs. The contract:
``docs/wrappers.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

from ethiplan.agent.train import Progress, Trainer, TrainResult, train
from ethiplan.errors import ConfigError, RunFolderError
from ethiplan.spec.options import TrainingOptions, resolve, to_yaml


def resolve_env_options(options: TrainingOptions | Mapping[str, Any] | None) -> TrainingOptions:
    """``options`` as :class:`~ethiplan.spec.options.TrainingOptions`: given, or the defaults
    updated by a mapping of option names to values (each through the one validator).

    Raises:
        ConfigError: an unknown or invalid option.
    """
    if isinstance(options, TrainingOptions):
        return options
    return resolve(None, None, dict(options or {}))


def describe_env(env) -> dict:
    """What ``run.json`` records of a wrapped env: enough to tell whether a policy fits an env."""
    def attr(name, default=None):
        try:
            return env.get_wrapper_attr(name)
        except AttributeError:
            return default

    spec = getattr(env, "spec", None)
    return {"env_id": getattr(spec, "id", None), "task": attr("task"), "hard": list(attr("hard", ()) or ()),
            "soft": dict(attr("soft", {}) or {}), "label_names": list(attr("label_names", ())),
            "observation_space": str(env.observation_space), "action_space": str(env.action_space)}


@dataclass
class EnvTrainResult(TrainResult):
    """:class:`~ethiplan.agent.train.TrainResult` with the saved (best evaluated) policy."""

    policy: "EnvPolicy | None" = None


def train_env(make_env: Callable[[], Any], options: TrainingOptions | Mapping[str, Any] | None = None, *,
              out: str | Path | None = None, satisfaction: float = 0.9, consecutive: int = 2,
              progress: Callable[[Progress], None] | None = None,
              stop: Callable[[], bool] | None = None) -> EnvTrainResult:
    """Train ethiplan's recurrent Q-learner on copies of ``make_env()`` (a wrapped Gymnasium env).

    Args:
        make_env: returns a fresh :class:`~ethiplan.wrappers.NormProduct` (or an env
            following its info contract, with its ``label_names``, ``ldgba`` and
            ``step_cost``), ``Discrete`` actions, a ``Discrete`` or ``Box`` observation space.
        options: :class:`~ethiplan.spec.options.TrainingOptions`, or a mapping of option
            names to values over the defaults (``{"max_env_steps": 50_000, "obs_history": 1}``).
        out: a run folder to write (missing or empty): ``run.json``, ``config.yaml``,
            ``metrics.csv``, ``eval.csv``, ``checkpoint.pt``, ``policy.pt``; no ``spec.eth``.
        satisfaction, consecutive: the early stop: the greedy evaluation's satisfaction
            rate at least ``satisfaction`` in ``consecutive`` evaluations in a row
            (with the ``early_stop`` option; see :mod:`ethiplan.eval.wrapped`).
        progress: gets a :class:`~ethiplan.agent.train.Progress` at each log and evaluation.
        stop: polled every step; True ends the run cleanly ('interrupted').

    Returns:
        How the run ended, with ``policy``: the best evaluated policy (the one ``policy.pt`` holds).

    Raises:
        ConfigError: a bad option, or ``shield`` or a teacher (they need a spec's model).
        SourceError: the env does not follow the contract.
        RunFolderError: ``out`` holds files.
    """
    import torch

    from ethiplan.agent.checkpoint import RunFolder
    from ethiplan.agent.sources import vector_source
    from ethiplan.eval.wrapped import EnvEvalCallback
    from ethiplan.version import __version__

    cfg = resolve_env_options(options)
    if cfg.shield:
        raise ConfigError("train_env: the shield option needs a spec's product (ethiplan train --shield); "
                          "a wrapped env has no model to build it from")
    if cfg.teacher or cfg.teacher_margin > 0:
        raise ConfigError("train_env: the teacher options need a spec's exact optimum (ethiplan train --teacher); "
                          "a wrapped env has no model to compute it from")
    evaluation = EnvEvalCallback(make_env, cfg, satisfaction=satisfaction, consecutive=consecutive)
    source = vector_source(make_env, int(cfg.num_envs), int(cfg.seed))
    described = describe_env(source.env.envs[0])
    folder = None
    try:
        trainer = Trainer(None, cfg, source=source)
        if out is not None:
            folder = RunFolder(out)
            extra = {"ethiplan_version": __version__, "torch_version": str(torch.__version__),
                     "train_env": {"satisfaction": float(satisfaction), "consecutive": int(consecutive)}}
            folder.create(None, to_yaml(cfg, extra=extra), env=described)
            evaluation.folder = folder
        result = train(None, cfg, trainer=trainer, callbacks=[evaluation], callback=progress, stop=stop,
                       folder=folder)
    finally:
        evaluation.close()
        source.env.close()
        if folder is not None:
            folder.close()
    return EnvTrainResult(**vars(result), policy=EnvPolicy.from_state(trainer.policy_state(), described))


@dataclass
class EnvPolicy:
    """A greedy policy trained by :func:`train_env` (:func:`load_env_policy` reopens one).

    Attributes:
        net, shape: the Q-network and its :class:`~ethiplan.agent.network.NetworkShape`.
        evaluation: the ``eval.csv`` row of the evaluation that selected it (None without one).
        env: the env it was trained on, as ``run.json`` describes it (:func:`describe_env`).
    """

    net: Any
    shape: Any
    evaluation: dict | None
    env: dict

    @classmethod
    def from_state(cls, state: dict, env: dict) -> "EnvPolicy":
        from ethiplan.agent.network import NetworkShape, QNetwork

        shape = NetworkShape(**state["shape"])
        net = QNetwork(shape)
        net.load_state_dict(state["net"])
        net.eval()
        return cls(net=net, shape=shape, evaluation=state.get("evaluation"), env=env)

    def check(self, env) -> None:
        """Raise unless ``env`` (one copy, or a vector env's first) fits the policy's network.

        Raises:
            RunFolderError: the label alphabet, the action or the observation space differ.
        """
        env = getattr(env, "envs", [env])[0]
        now = describe_env(env)
        wrong = [f"{key} {now[key]!r} (the policy's: {self.env.get(key)!r})"
                 for key in ("label_names", "observation_space", "action_space") if now[key] != self.env.get(key)]
        if wrong:
            raise RunFolderError("the policy does not fit this env: " + ", ".join(wrong))

    def vector_policy(self, env, device="cpu"):
        """The policy on the vector env ``env`` (the :class:`~ethiplan.envs.rollout.Policy` interface:
        ``reset(obs, info)``, ``act(obs, info)``, ``observe(...)``)."""
        from ethiplan.eval.wrapped import network_policy

        self.check(env)
        return network_policy(self.net, self.shape, env, device=device)

    def evaluate(self, make_env: Callable[[], Any], episodes: int = 1000, *, seed: int = 0, steps: int = 10_000,
                 num_envs: int = 32, gamma: float = 1.0):
        """``episodes`` greedy episodes on copies of ``make_env()`` (each cut at ``steps`` steps):
        an :class:`~ethiplan.eval.wrapped.EnvEpisodes` (``.rates()``: its figures)."""
        from ethiplan.eval.wrapped import eval_env, rollout_env

        env = eval_env(make_env, min(num_envs, episodes), steps)
        try:
            return rollout_env(env, self.vector_policy(env), episodes=episodes, seed=seed, gamma=gamma)
        finally:
            env.close()

    def choose(self, obs, labels, z=None, mask=None):
        """Greedy actions of history windows: ``obs`` ``(B, p)`` indices or ``(B, p, features)`` vectors
        (see :mod:`ethiplan.agent.sources`; with ``action_inputs`` each with its move, as
        :class:`~ethiplan.agent.history.Histories` adds it), ``labels`` ``(B, k)`` label codes; all actions valid
        unless ``mask``; ``z`` (automaton-aware networks only) ``q * 2**sets + frontier``."""
        import numpy as np

        from ethiplan.agent.policy import NetworkPolicy

        obs = np.asarray(obs)
        if mask is None:
            mask = np.ones((len(obs), self.shape.num_actions), dtype=bool)
        z = np.zeros(len(obs), dtype=np.int64) if z is None else np.asarray(z)
        return NetworkPolicy(self.net, self.shape).choose(obs, np.asarray(labels), z, mask)


def load_env_policy(folder: str | Path) -> EnvPolicy:
    """The saved policy of a :func:`train_env` run folder (``policy.pt`` and ``run.json``'s env).

    Raises:
        RunFolderError: not a run folder of :func:`train_env` (a spec's run: use ``ethiplan eval``),
            or a missing or corrupt file.
    """
    from ethiplan.agent.checkpoint import POLICY, RunFolder, torch_load

    run = RunFolder(folder)
    manifest = run.read_manifest()
    if manifest is None or "env" not in manifest:
        raise RunFolderError(f"{run.path}: not a run folder of train_env (its run.json describes no env; "
                             "a spec's run folder opens with `ethiplan eval SPEC --run DIR`)")
    state = torch_load(run.path / POLICY)
    try:
        return EnvPolicy.from_state(state, manifest["env"])
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise RunFolderError(f"{run.path / POLICY}: not an ethiplan policy ({type(exc).__name__}: {exc})") from None
