"""The ``training`` section: every option of Algorithm 1, in one table.

:class:`TrainingConfig` is the table. Each field is one option a spec may set,
with its type, its default (the paper's value where the paper gives one) and a
one-line doc, CleanRL style; ``ethiplan check`` and the README list them from
here. A later issue adds an option by adding a field: the parser, the
validation and the summary pick it up.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from typing import Any


def option(default: Any, doc: str, *, low: float | None = None, high: float | None = None) -> Any:
    """A training option: its default, its one-line doc, and its allowed range."""
    return field(default=default, metadata={"doc": doc, "low": low, "high": high})


@dataclass(frozen=True)
class TrainingConfig:
    """Hyper-parameters of Algorithm 1 (deep recurrent Q-learning on the product)."""

    episodes: int = option(25000, "number of training episodes E", low=1)
    steps: int = option(800, "steps per episode N", low=1)
    obs_history: int = option(5, "length p of the observation sequence fed to the network", low=1)
    label_history: int = option(3, "length k of the label sequence fed to the network", low=1)
    batch: int = option(32, "mini-batch size M of each training update", low=1)
    target_update: int = option(50, "steps K between copies of Q_e into the target network Q_t", low=1)
    gamma: float = option(0.95, "discount factor gamma", low=0.0, high=1.0)
    learning_rate: float = option(1e-3, "learning rate alpha of the optimiser", low=0.0)
    epsilon_start: float = option(1.0, "exploration rate epsilon at the first step", low=0.0, high=1.0)
    epsilon_end: float = option(0.05, "exploration rate epsilon after the decay", low=0.0, high=1.0)
    epsilon_decay_fraction: float = option(
        0.5, "fraction of all training steps over which epsilon decays linearly", low=0.0, high=1.0
    )
    replay_size: int = option(100_000, "capacity of the replay memory D, in transitions", low=1)
    seed: int = option(0, "seed of the run's random generators", low=0)
    random_start: bool = option(True, "start each episode in a random cell (Algorithm 1, line 7)")
    end_on_violation: bool = option(True, "end an episode when the automaton reaches its trap")
    # Options the paper leaves open (the learner of ethiplan.agent; see docs/training.md).
    num_envs: int = option(16, "parallel environment copies collected together (one batched forward)", low=1)
    updates_per_step: float = option(1.0, "gradient updates per step of all copies (fractions: every k-th step)", low=0.0)
    learning_starts: int = option(2_000, "environment steps of collection before the first update", low=0)
    epsilon_decay_steps: int = option(
        60_000, "environment steps of the linear epsilon decay (0: epsilon_decay_fraction of the budget)", low=0
    )
    max_env_steps: int = option(300_000, "environment-step budget of the run (0: episodes x steps)", low=0)
    n_step: int = option(5, "n of the n-step return targets (1: Algorithm 1's one-step target)", low=1)
    double_dqn: bool = option(True, "Double DQN targets: the evaluation net picks, the target net values")
    huber: bool = option(True, "Huber (smooth L1) loss instead of the squared TD error")
    grad_clip: float = option(10.0, "clip the gradient norm to this (0: no clipping)", low=0.0)
    obs_hidden: int = option(64, "LSTM units of the observation sequence", low=1)
    label_hidden: int = option(16, "LSTM units of the label sequence", low=1)
    fc_hidden: int = option(64, "units of each fully connected hidden layer", low=1)
    fc_layers: int = option(2, "fully connected hidden layers after the concatenation", low=0)
    automaton_aware: bool = option(False, "feed the automaton state q and the frontier to the Q-head too")
    eval_every: int = option(5_000, "environment steps between greedy evaluations (0: none)", low=0)
    eval_episodes: int = option(20, "episodes of each greedy evaluation (from the spec's start)", low=1)
    eval_steps: int = option(0, "steps of an evaluation episode (0: enough for eval_cycles optimal cycles)", low=0)
    eval_cycles: int = option(2, "complete task cycles an evaluation episode must show", low=1)
    eval_tolerance: float = option(0.15, "a cycle may be this much longer than the optimal one", low=0.0)
    eval_success: float = option(0.95, "fraction of evaluation episodes that must follow the optimal cycle", low=0.0, high=1.0)
    early_stop: bool = option(True, "stop when a greedy evaluation meets the optimal-cycle criterion")
    absorbing_trap: bool = option(
        True, "a violation's target adds the trap's value (the step cost forever), not 0: ending an episode never saves costs"
    )

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


OPTIONS: dict[str, dataclasses.Field] = {f.name: f for f in dataclasses.fields(TrainingConfig)}
"""Option name -> its field (``.type`` as a string, ``.default``, ``.metadata['doc']``)."""


def defaults() -> dict[str, Any]:
    """Every option at its default."""
    return TrainingConfig().as_dict()


class OptionError(ValueError):
    """A training option's key or value is wrong; ``hint`` says what would do."""

    def __init__(self, message: str, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint


def _type_name(f: dataclasses.Field) -> str:
    return f.type if isinstance(f.type, str) else f.type.__name__


def coerce(key: str, text: str, kind: str) -> Any:
    """The value of option ``key`` written as ``text`` (a NUMBER, NAME or STRING token).

    Raises:
        OptionError: unknown key, wrong type, or out of range.
    """
    if key not in OPTIONS:
        close = difflib.get_close_matches(key, OPTIONS, n=1)
        hint = f"did you mean '{close[0]}'?" if close else "known options: " + ", ".join(OPTIONS)
        raise OptionError(f"unknown training option '{key}'", hint)
    f = OPTIONS[key]
    typ = _type_name(f)
    if typ == "bool":
        if kind == "NAME" and text in ("true", "false"):
            return text == "true"
        raise OptionError(f"training option '{key}' must be true or false, got {text!r}")
    if kind != "NUMBER":
        raise OptionError(f"training option '{key}' must be a number, got {text!r}", f"{key}: {f.metadata['doc']}")
    if typ == "int":
        body = text.lstrip("+-")
        if not body.isdigit():
            raise OptionError(f"training option '{key}' must be an integer, got {text!r}")
        value: Any = int(text)
    else:
        value = float(text)
        if not math.isfinite(value):
            raise OptionError(f"training option '{key}' must be a finite number, got {text!r}")
    low, high = f.metadata["low"], f.metadata["high"]
    if (low is not None and value < low) or (high is not None and value > high):
        if low is not None and high is not None:
            want = f"in [{low:g}, {high:g}]"
        elif low is not None:
            want = f"at least {low:g}"
        else:
            want = f"at most {high:g}"
        raise OptionError(f"training option '{key}' must be {want}, got {text}", f"{key}: {f.metadata['doc']}")
    return value


def cross_check(values: dict[str, Any]) -> tuple[str, str] | None:
    """Constraints between options: ``(key to blame, message)`` or ``None``."""
    if values["epsilon_end"] > values["epsilon_start"]:
        return "epsilon_end", "epsilon_end must not exceed epsilon_start"
    if values["replay_size"] < values["batch"]:
        return "replay_size", "replay_size must be at least the batch size"
    return None


def options_markdown() -> str:
    """The options as a Markdown table (the README's copy is checked against it)."""

    def shown(value: Any) -> str:
        return ("true" if value else "false") if isinstance(value, bool) else repr(value)

    lines = ["| option | type | default | meaning |", "|---|---|---|---|"]
    for name, f in OPTIONS.items():
        lines.append(f"| `{name}` | {_type_name(f)} | {shown(f.default)} | {f.metadata['doc']} |")
    return "\n".join(lines) + "\n"
