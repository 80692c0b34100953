"""Every option of a training run, in one typed table (CleanRL style).

:class:`TrainingOptions` is the table. Each field is one option, with its
type, its default (the paper's value where the paper gives one), its allowed
range and a one-line doc; the spec's ``training`` section, ``--config
FILE.yaml``, the ``ethiplan train`` flags, ``ethiplan check`` and the README
all read it from here. A field's ``scope`` says where it may be set:

* ``"spec"``: the hyper-parameters of Algorithm 1 and of the learner; a
  ``.eth`` file's ``training`` section, a YAML file or the command line;
* ``"run"``: how one run executes (device, threads, time limit, checkpoint
  period, ``--shield``); a YAML file or the command line only, so a spec
  describes the same learning problem on any machine.

A field with a ``flag`` is also an ``ethiplan train`` option
(:func:`cli_options`).

Resolution order (later wins, :func:`resolve`): the defaults, the spec's
``training`` section, the ``--config`` YAML file, the command line
(``--set KEY=VALUE`` items, :func:`assignments`, then the flags). Every
value goes through one validator, :func:`check_option`, so a bad value reads
the same wherever it was written; only the location differs (a line and
column in a spec, the file name of a YAML file, ``command line``).

This module imports neither torch nor gymnasium (``ethiplan --help`` reads it).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ethiplan.errors import ConfigError

Scope = Literal["spec", "run"]

DEVICES = ("auto", "cpu", "cuda")

# ``--teacher``'s margin, as a fraction of the acceptance reward: the one the suite was measured with.
TEACHER_MARGIN = 0.05

# ``epsilon_decay_steps: 0`` decays over this fraction of the step budget.
EPSILON_BUDGET_FRACTION = 0.5


def option(default: Any, doc: str, *, low: float | None = None, high: float | None = None, scope: Scope = "spec",
           flag: str | None = None, flag_value: Any = None, flag_help: str | None = None) -> Any:
    """A table field: its default, one-line doc and allowed range.

    Args:
        default: the value when nothing sets the option.
        doc: one line, lower case; the help text of the README, ``check`` and the flag.
        low, high: the closed range of a number (None: unbounded).
        scope: ``"spec"`` (any source) or ``"run"`` (YAML and command line only).
        flag: the ``ethiplan train`` flag, e.g. ``"--envs"``, or
            ``"--automaton-aware/--task-unaware"`` for a pair of switches.
        flag_value: for a one-way switch (``--shield``, ``--no-early-stop``):
            the value it sets when given.
        flag_help: the flag's help when ``doc`` does not read right for it
            (a one-way switch that turns an option off).
    """
    return field(default=default, metadata={"doc": doc, "low": low, "high": high, "scope": scope, "flag": flag,
                                            "flag_value": flag_value, "flag_help": flag_help})


@dataclass(frozen=True)
class TrainingOptions:
    """Hyper-parameters of Algorithm 1 (deep recurrent Q-learning on the product) and the options of a run."""

    episodes: int = option(25000, "number of training episodes E (the step budget is E x N env steps)", low=1,
                           flag="--episodes")
    steps: int = option(800, "steps per episode N", low=1, flag="--steps")
    obs_history: int = option(5, "length p of the observation sequence fed to the network", low=1)
    label_history: int = option(
        3, "length k of the label sequence fed to the network (0: derived from the spec, the shortest k >= 3 whose "
           "window tells the automaton state apart on the optimal policy's routes; docs/training.md)", low=0)
    batch: int = option(64, "mini-batch size M of each training update", low=1)
    target_update: int = option(50, "steps K between copies of Q_e into the target network Q_t", low=1)
    gamma: float = option(0.95, "discount factor gamma", low=0.0, high=1.0)
    learning_rate: float = option(1e-3, "learning rate alpha of the optimiser", low=0.0)
    epsilon_start: float = option(1.0, "exploration rate epsilon at the first step", low=0.0, high=1.0)
    epsilon_end: float = option(0.05, "exploration rate epsilon after the decay", low=0.0, high=1.0)
    replay_size: int = option(100_000, "capacity of the replay memory D, in transitions", low=1)
    seed: int = option(0, "seed of the run's random generators", low=0, flag="--seed")
    random_start: bool = option(True, "start each episode in a random cell (Algorithm 1, line 7)")
    end_on_violation: bool = option(True, "end an episode when the automaton reaches its trap")
    # Options the paper leaves open (the learner of ethiplan.agent; see docs/training.md).
    num_envs: int = option(16, "parallel environment copies collected together (one batched forward)", low=1,
                           flag="--envs")
    updates_per_step: float = option(1.0, "gradient updates per step of all copies (fractions: every k-th step)",
                                     low=0.0)
    learning_starts: int = option(2_000, "environment steps of collection before the first update", low=0)
    epsilon_decay_steps: int = option(
        60_000, "environment steps of the linear epsilon decay (0: half the step budget)", low=0)
    max_env_steps: int = option(1_000_000, "environment-step budget of the run (0: episodes x steps)", low=0,
                                flag="--max-env-steps")
    n_step: int = option(5, "n of the n-step return targets (1: Algorithm 1's one-step target)", low=1)
    double_dqn: bool = option(True, "Double DQN targets: the evaluation net picks, the target net values")
    huber: bool = option(True, "Huber (smooth L1) loss instead of the squared TD error")
    grad_clip: float = option(10.0, "clip the gradient norm to this (0: no clipping)", low=0.0)
    obs_hidden: int = option(64, "LSTM units of the observation sequence", low=1)
    label_hidden: int = option(16, "LSTM units of the label sequence", low=1)
    fc_hidden: int = option(64, "units of each fully connected hidden layer", low=1)
    fc_layers: int = option(2, "fully connected hidden layers after the concatenation", low=0)
    dueling: bool = option(
        False, "a dueling head (Wang et al. 2016): the last hidden layer split into a value and an advantage "
               "stream, Q = V + A - mean(A)")
    obs_coordinates: int = option(
        0, "the observed cell's place on the map as more inputs of the observation LSTM: 0 none; n >= 1 its row "
           "and column scaled to [-1, 1], and their sines and cosines at n - 1 octaves (a spec's grid only)",
        low=0, high=8)
    action_inputs: bool = option(
        True, "the move that led to each observation as another input of the observation LSTM (Fig. 1's agent "
               "sees observations and labels only)")
    automaton_aware: bool = option(False, "feed the automaton state q and the frontier to the Q-head too",
                                   flag="--automaton-aware/--task-unaware")
    eval_every: int = option(5_000, "environment steps between greedy evaluations (0: none)", low=0)
    eval_episodes: int = option(20, "episodes of each greedy evaluation (from the spec's start)", low=1)
    eval_random_steps: int = option(
        0, "random valid actions at the start of each evaluation episode (0: the policy acts from its first step, "
           "on padded histories; training's first p steps are random either way)", low=0)
    eval_steps: int = option(0, "steps of an evaluation episode (0: enough for eval_cycles optimal cycles)", low=0)
    eval_cycles: int = option(2, "complete task cycles an evaluation episode must show", low=1)
    eval_tolerance: float = option(0.15, "a cycle may be this much longer than the optimal one", low=0.0)
    eval_success: float = option(0.95, "fraction of evaluation episodes that must follow the optimal cycle",
                                 low=0.0, high=1.0)
    eval_confirm: int = option(
        100, "episodes of the spec's full length that confirm an evaluation before it stops the run or becomes the "
            "saved policy (0: none)", low=0)
    eval_reconfirm: bool = option(
        True, "a clean confirmation is repeated on eval_confirm fresh episodes, and the two together (their "
              "pooled rates) decide whether the run stops and how the policy ranks")
    eval_audit: int = option(
        300, "fresh episodes of the spec's full length, the same for every policy judged, on which an evaluation "
             "that meets the criterion is judged before the early stop ends the run (training goes on where it "
             "fails), and the last few clean candidates at the run's end; the best by the audited keys is saved "
             "(0: none)", low=0)
    early_stop: bool = option(True, "stop when a greedy evaluation meets the optimal-cycle criterion and its policy "
                                    "passes the audit (eval_audit)",
                              flag="--no-early-stop", flag_value=False,
                              flag_help="Train for the whole budget, even once the policy is optimal.")
    explore_bonus: float = option(
        0.1, "count-based exploration bonus beta: the replayed reward adds beta x accept / sqrt(n), n the visits "
             "of the agent's view (last observation and label window); 0: none", low=0.0)
    explore_until_clean: bool = option(
        True, "the exploration bonus only until an evaluation was clean (and explore_clean_after has passed); from "
              "then on the targets replay the rewards without it (it pays for rarely seen views, such as a label "
              "window made by stepping off a goal and back, on routes the task values alike)")
    explore_clean_after: float = option(
        0.5, "with explore_until_clean, the bonus is dropped only once this fraction of the budget has passed too, "
             "so a run that meets the criterion before then trains exactly as without it (0: at the first clean "
             "evaluation)", low=0.0, high=1.0)
    explore_repeat: float = option(
        0.0, "temporally extended epsilon-greedy (Dabney et al. 2021): an exploratory move is repeated for n steps, "
             "n drawn from a zeta distribution of this exponent mu (P(n) ~ n^-mu), at most the map's longer side "
             "(the episode length on a wrapped env), while it stays valid; 0: one step (plain epsilon-greedy)",
        low=0.0, high=10.0)
    explore_temperature: float = option(
        0.003, "Boltzmann exploration: the steps that are not random take an action drawn from softmax(Q / T) over "
             "the valid actions, T this fraction of the acceptance reward, instead of the greedy one; 0: greedy",
        low=0.0)
    prioritized_replay: float = option(
        0.0, "alpha of proportional prioritized replay (Schaul et al. 2016): a step is replayed with probability "
             "proportional to (|TD error| + 0.01)^alpha, its update weighted by (N P)^-beta, beta from 0.4 to 1 over "
             "the step budget (0: uniform replay)", low=0.0, high=1.0)
    prefix_starts: float = option(
        0.0, "fraction of training episodes that start after a random word of label sets: in the automaton state "
             "it leads to, with the word as the label window (0: none)", low=0.0, high=1.0)
    advantage_learning: float = option(
        0.0, "advantage learning alpha: the target subtracts alpha (max_b Q_t(s, b) - Q_t(s, a)), which widens the "
             "gap between the best action and the others (0: plain DQN targets)", low=0.0, high=0.99)
    advantage_from_clean: bool = option(
        False, "advantage learning only from the first clean evaluation on (as the self-imitation term); before, "
               "plain targets")
    self_imitation: float = option(
        1.0, "weight of a self-imitation term from the first clean evaluation on: Q(s, a) is pushed up to the "
             "discounted task return the run's own episode earned from (s, a) where it exceeds it (Oh et al. 2018; "
             "0: none)", low=0.0)
    eval_average: float = option(
        0.999, "once an evaluation was clean, also evaluate an exponential moving average of the network's weights "
               "(this decay per gradient step) on each evaluation's episodes; the better of the two by the selection "
               "key counts (0: the latest weights only; a spec's own product env only)", low=0.0, high=0.9999)
    absorbing_trap: bool = option(
        True, "a violation's target adds the trap's value (the step cost forever), not 0: ending an episode never "
              "saves costs")
    # -- Options of a run (YAML file or command line only) --
    device: str = option("auto", "torch device: auto (cuda if available), cpu or cuda", scope="run", flag="--device")
    threads: int = option(1, "torch CPU threads (small networks run fastest on one)", low=1, scope="run")
    torch_compile: bool = option(
        False, "compile each update's loss, backward and optimiser step with torch.compile (1.1x-1.9x faster "
               "updates on a CPU; needs a C++ compiler; each new network shape compiles for seconds, the first on a "
               "machine for about half a minute; docs/training.md)", scope="run")
    time_limit: float = option(0.0, "stop after this many seconds of training (0: no limit; a --resume counts "
                                    "its own seconds only)", low=0.0, scope="run",
                               flag="--time-limit")
    checkpoint_every: int = option(20_000, "environment steps between checkpoints (0: only at the end)", low=0,
                                   scope="run")
    log_every: int = option(2_000, "environment steps between progress reports", low=1, scope="run")
    shield: bool = option(False, "restrict every action to the belief-support shield of the hard norms "
                                 "(docs/shield.md)", scope="run", flag="--shield", flag_value=True)
    teacher: bool = option(
        False, "privileged shaping: the replayed reward adds gamma V(s') - V(s), V the exact optimal value of the "
               "fully observable product state (docs/training.md; a diagnostic, not the paper's agent)", scope="run")
    teacher_margin: float = option(
        0.0, "privileged teacher: each update adds DQfD's large-margin loss max_a [Q(h, a) + m [a != a*]] - Q(h, a*), "
             "a* the exact optimum's action in the fully observable product state, m this fraction of the acceptance "
             "reward (docs/training.md; a diagnostic, not the paper's agent; 0: none)", low=0.0, scope="run",
        flag="--teacher", flag_value=TEACHER_MARGIN,
        flag_help=f"Train with a privileged teacher: DQfD's margin loss toward the exact optimum's actions in the "
                  f"fully observable product state, a margin of {TEACHER_MARGIN} of the acceptance reward "
                  f"(--set teacher_margin=M for another). A diagnostic, not the paper's agent (docs/training.md).")

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def budget_steps(self) -> int:
        """The run's environment-step budget: ``episodes * steps``, capped by ``max_env_steps``."""
        total = int(self.episodes) * int(self.steps)
        cap = int(self.max_env_steps)
        return min(total, cap) if cap > 0 else total

    @property
    def epsilon_steps(self) -> int:
        """The length of the linear epsilon decay, in environment steps."""
        if self.epsilon_decay_steps > 0:
            return int(self.epsilon_decay_steps)
        return max(1, int(EPSILON_BUDGET_FRACTION * self.budget_steps))

    def epsilon_at(self, env_steps: int) -> float:
        """The exploration rate after ``env_steps`` environment steps (linear decay)."""
        frac = min(1.0, env_steps / self.epsilon_steps)
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)


FIELDS: dict[str, dataclasses.Field] = {f.name: f for f in dataclasses.fields(TrainingOptions)}
"""Option name -> its field (``.type`` as a string, ``.default``, ``.metadata``)."""

SPEC_OPTIONS: dict[str, dataclasses.Field] = {k: f for k, f in FIELDS.items() if f.metadata["scope"] == "spec"}
"""The options a spec's ``training`` section may set."""

DEFAULTS = TrainingOptions()
"""Every option at its default (the one place a default is written)."""

FORMER_DEFAULTS: dict[str, Any] = {"action_inputs": False, "eval_audit": 0, "eval_reconfirm": False,
                                   "explore_temperature": 0.0, "explore_until_clean": False,
                                   "explore_clean_after": 0.0}
"""Options whose default changed, with the value a run trained with when its ``config.yaml`` was
written before the option existed (every ``config.yaml`` since lists every option)."""


def defaults(scope: Scope | None = "spec") -> dict[str, Any]:
    """The options of ``scope`` (None: all) at their defaults; ``Spec.training`` starts from ``defaults()``."""
    return {k: getattr(DEFAULTS, k) for k, f in FIELDS.items() if scope is None or f.metadata["scope"] == scope}


class OptionError(ValueError):
    """A training option's key or value is wrong; ``hint`` says what would do.

    The caller adds where the value was written (:class:`~ethiplan.errors.SpecError`
    for a spec, :class:`~ethiplan.errors.ConfigError` otherwise).
    """

    def __init__(self, message: str, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint


def type_name(f: dataclasses.Field) -> str:
    """``int``, ``float``, ``bool`` or ``str``: the type of an option."""
    return f.type if isinstance(f.type, str) else f.type.__name__


def _range_text(low: float | None, high: float | None) -> str:
    if low is not None and high is not None:
        return f"in [{low:g}, {high:g}]"
    return f"at least {low:g}" if low is not None else f"at most {high:g}"


def check_option(key: str, value: Any, scope: Scope | None = None) -> Any:
    """``value`` as the type of option ``key``, range-checked: the one validator of every source.

    ``scope="spec"`` refuses the run options (a spec's ``training`` section);
    None accepts every option (YAML and the command line). Booleans may be
    written ``true``/``false`` (any case); an integer option takes an
    integral number (``1e3``, ``1000.0``).

    Raises:
        OptionError: unknown key, wrong type, out of range, or a run option in a spec.
    """
    known = SPEC_OPTIONS if scope == "spec" else FIELDS
    if key not in known:
        if key in FIELDS:
            flag = FIELDS[key].metadata["flag"]
            raise OptionError(f"training option '{key}' cannot be set in a spec (it belongs to a run)",
                              f"set it with {flag + ' or ' if flag else ''}--config FILE.yaml")
        close = difflib.get_close_matches(key, known, n=1)
        hint = f"did you mean '{close[0]}'?" if close else "known options: " + ", ".join(known)
        raise OptionError(f"unknown training option '{key}'", hint)
    f = FIELDS[key]
    typ = type_name(f)
    doc_hint = f"{key}: {f.metadata['doc']}"
    if typ == "bool":
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        if not isinstance(value, bool):
            raise OptionError(f"training option '{key}' must be true or false, got {value!r}")
        return value
    if typ == "str":
        if not isinstance(value, str):
            raise OptionError(f"training option '{key}' must be a string, got {value!r}", doc_hint)
        if key == "device" and value not in DEVICES and not value.startswith("cuda:"):
            raise OptionError(f"training option 'device' must be auto, cpu, cuda or cuda:N, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise OptionError(f"training option '{key}' must be a number, got {value!r}", doc_hint)
    if not math.isfinite(value):
        raise OptionError(f"training option '{key}' must be a finite number, got {value!r}")
    if typ == "int":
        if isinstance(value, float) and not value.is_integer():
            raise OptionError(f"training option '{key}' must be an integer, got {value!r}")
        value = int(value)
    else:
        value = float(value)
    low, high = f.metadata["low"], f.metadata["high"]
    if (low is not None and value < low) or (high is not None and value > high):
        raise OptionError(f"training option '{key}' must be {_range_text(low, high)}, got {value!r}", doc_hint)
    return value


def spec_value(key: str, text: str, kind: str) -> Any:
    """The value of option ``key`` written in a spec as ``text`` (a NUMBER, NAME or STRING token).

    Raises:
        OptionError: as :func:`check_option` with ``scope="spec"``.
    """
    value: Any = text
    if kind == "NUMBER":
        body = text.lstrip("+-")
        value = int(text) if body.isdigit() else float(text)
    return check_option(key, value, "spec")


def text_value(key: str, text: str) -> Any:
    """The value of option ``key`` written on a command line as ``text`` (``--set KEY=TEXT``), checked.

    Numbers are read by the option's type (an integer option also takes ``1e3``); booleans and
    strings are :func:`check_option`'s to read.

    Raises:
        OptionError: as :func:`check_option` (any scope).
    """
    text = text.strip()
    value: Any = text
    f = FIELDS.get(key)
    if f is not None and type_name(f) in ("int", "float"):
        try:
            value = int(text) if type_name(f) == "int" and re.fullmatch(r"[+-]?\d+", text) else float(text)
        except ValueError:
            pass  # check_option names the expected type
    return check_option(key, value)


def assignments(items: list[str], flag: str = "--set") -> dict[str, Any]:
    """``KEY=VALUE`` items of a command line as checked option values (a key given twice: the last wins).

    Raises:
        ConfigError: an item that is not ``KEY=VALUE``, an unknown option or a bad value.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip() or not text.strip():
            raise ConfigError(f"{flag}: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = text_value(key.strip(), text)
        except OptionError as exc:
            raise _config_error(f"{flag} {item}", exc) from None
    return out


def cross_check(values: dict[str, Any]) -> tuple[str, str] | None:
    """Constraints between options: ``(key to blame, message)`` or ``None``."""
    if values["epsilon_end"] > values["epsilon_start"]:
        return "epsilon_end", "epsilon_end must not exceed epsilon_start"
    if values["replay_size"] < values["batch"]:
        return "replay_size", "replay_size must be at least the batch size"
    if 0.0 < values["explore_repeat"] <= 1.0:
        return "explore_repeat", "explore_repeat must be 0 (off) or above 1 (a zeta exponent; 2 is Dabney et al.'s)"
    return None


def _config_error(source: str, exc: OptionError) -> ConfigError:
    hint = f" ({exc.hint})" if exc.hint else ""
    return ConfigError(f"{source}: {exc.message}{hint}")


def check_values(values: dict[str, Any], source: str) -> dict[str, Any]:
    """Every entry of ``values`` through :func:`check_option` (any scope).

    Raises:
        ConfigError: the first bad entry, its message prefixed with ``source``.
    """
    out = {}
    for key, value in values.items():
        try:
            out[str(key)] = check_option(str(key), value)
        except OptionError as exc:
            raise _config_error(source, exc) from None
    return out


def load_yaml(path: str | Path) -> dict[str, Any]:
    """The options of a YAML file (a mapping of option names to values), checked.

    Raises:
        ConfigError: the file cannot be read, is not UTF-8 YAML (a YAML tag that builds a Python
            object is refused) or not a mapping, or holds a bad option.
    """
    from ethiplan.textio import parse_yaml, read_text

    data = parse_yaml(read_text(path, ConfigError, what="config file"), path, ConfigError)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of option names to values")
    return check_values(data, str(path))


def resolve(spec_training: dict | None, yaml_options: dict | None = None,
            overrides: dict | None = None) -> TrainingOptions:
    """The run's options: defaults < spec ``training`` < YAML < command line.

    ``spec_training`` is a spec's (validated) ``training`` dict; keys the
    table does not know are ignored. ``yaml_options`` and ``overrides`` are
    checked (:func:`check_option`); ``overrides`` entries that are ``None``
    are ignored (an option not given).

    Raises:
        ConfigError: an unknown or invalid option, or inconsistent options.
    """
    values = DEFAULTS.as_dict()
    values.update({k: v for k, v in (spec_training or {}).items() if k in FIELDS})
    values.update(check_values(yaml_options or {}, "config"))
    values.update(check_values({k: v for k, v in (overrides or {}).items() if v is not None}, "command line"))
    problem = cross_check(values)
    if problem is not None:
        raise ConfigError(problem[1])
    return TrainingOptions(**values)


def to_yaml(options: TrainingOptions, extra: dict[str, Any] | None = None) -> str:
    """``config.yaml`` of a run folder: every resolved option, then ``extra`` (versions, ...)."""
    import yaml

    data = dict(options.as_dict())
    if extra:
        data.update(extra)
    return yaml.safe_dump(data, sort_keys=False)


def options_markdown() -> str:
    """The spec's options as a Markdown table (the README's copy is checked against it)."""

    def shown(value: Any) -> str:
        return ("true" if value else "false") if isinstance(value, bool) else repr(value)

    lines = ["| option | type | default | meaning |", "|---|---|---|---|"]
    for name, f in SPEC_OPTIONS.items():
        lines.append(f"| `{name}` | {type_name(f)} | {shown(f.default)} | {f.metadata['doc']} |")
    return "\n".join(lines) + "\n"
