"""Every option of a training run, in one dataclass (CleanRL style).

:class:`TrainConfig` extends the spec's ``training`` table
(:class:`ethiplan.spec.training.TrainingConfig`: the options a ``.eth`` file
may set, the paper's values as defaults) with the options of a run that only
the command line or a YAML file sets (the device, the time limit, the
checkpoint period). Each field has a one-line doc; ``docs/training.md`` lists
them.

Resolution order (later wins): the dataclass defaults, the spec's
``training`` block, the ``--config`` YAML file, the command-line options.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ethiplan.errors import EthiplanError
from ethiplan.spec.training import TrainingConfig, option


class ConfigError(EthiplanError):
    """A training option (from a YAML file or the command line) is unknown or invalid."""


@dataclass(frozen=True)
class TrainConfig(TrainingConfig):
    """Hyper-parameters of Algorithm 1 and the options of a run.

    The inherited fields are the spec's ``training`` options; the ones below
    are set by ``--config FILE.yaml`` or the command line only.
    """

    # -- Options of a run (command line or YAML only) --
    device: str = option("auto", "torch device: auto (cuda if available), cpu or cuda")
    threads: int = option(1, "torch CPU threads (small networks run fastest on one)", low=1)
    time_limit: float = option(0.0, "stop after this many seconds of training (0: no limit)", low=0.0)
    checkpoint_every: int = option(20_000, "environment steps between checkpoints (0: only at the end)", low=0)
    log_every: int = option(2_000, "environment steps between progress reports", low=1)
    shield: bool = option(False, "restrict every action to the belief-support shield of the hard norms (docs/shield.md)")

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def epsilon_steps(self) -> int:
        """The length of the linear epsilon decay, in environment steps."""
        explicit = int(getattr(self, "epsilon_decay_steps", 0))
        if explicit > 0:
            return explicit
        return max(1, int(self.epsilon_decay_fraction * self.budget_steps))

    @property
    def budget_steps(self) -> int:
        """The run's environment-step budget: ``episodes * steps``, capped by ``max_env_steps``."""
        total = int(self.episodes) * int(self.steps)
        cap = int(getattr(self, "max_env_steps", 0))
        return min(total, cap) if cap > 0 else total

    def epsilon_at(self, env_steps: int) -> float:
        """The exploration rate after ``env_steps`` environment steps (linear decay)."""
        frac = min(1.0, env_steps / self.epsilon_steps)
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)


FIELDS: dict[str, dataclasses.Field] = {f.name: f for f in dataclasses.fields(TrainConfig)}
"""Option name -> its field (``.type`` as a string, ``.default``, ``.metadata['doc']``)."""


def _type_name(f: dataclasses.Field) -> str:
    return f.type if isinstance(f.type, str) else f.type.__name__


def check_value(key: str, value: Any, source: str) -> Any:
    """``value`` as the type of option ``key``, range-checked.

    Raises:
        ConfigError: unknown key, wrong type or out of range; ``source`` says where it came from.
    """
    import difflib

    if key not in FIELDS:
        close = difflib.get_close_matches(key, FIELDS, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise ConfigError(f"{source}: unknown training option '{key}'{hint}")
    f = FIELDS[key]
    typ = _type_name(f)
    bad = ConfigError(f"{source}: option '{key}' must be {typ}, got {value!r} ({f.metadata['doc']})")
    if typ == "bool":
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        if not isinstance(value, bool):
            raise bad
        return value
    if typ == "str":
        if not isinstance(value, str):
            raise bad
        if key == "device" and value not in ("auto", "cpu", "cuda") and not value.startswith("cuda:"):
            raise ConfigError(f"{source}: option 'device' must be auto, cpu or cuda, got {value!r}")
        return value
    if isinstance(value, bool):
        raise bad
    if typ == "int":
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if not isinstance(value, int):
            raise bad
    else:
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise bad
        value = float(value)
    low, high = f.metadata.get("low"), f.metadata.get("high")
    if (low is not None and value < low) or (high is not None and value > high):
        want = " and ".join(
            s for s in (f"at least {low:g}" if low is not None else "", f"at most {high:g}" if high is not None else "") if s
        )
        raise ConfigError(f"{source}: option '{key}' must be {want}, got {value}")
    return value


def load_yaml(path: str | Path) -> dict[str, Any]:
    """The options of a YAML file (a mapping of option names to values)."""
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the config file: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of option names to values")
    return {str(k): check_value(str(k), v, str(path)) for k, v in data.items()}


def resolve(spec_training: dict | None, yaml_options: dict | None = None, overrides: dict | None = None) -> TrainConfig:
    """The run's configuration: defaults < spec ``training`` < YAML < command line.

    ``overrides`` entries that are ``None`` are ignored (an option not given).

    Raises:
        ConfigError: an unknown or invalid option, or inconsistent options.
    """
    values = TrainConfig().as_dict()
    for key, value in (spec_training or {}).items():
        if key in FIELDS:
            values[key] = value
    values.update(yaml_options or {})
    for key, value in (overrides or {}).items():
        if value is not None:
            values[key] = check_value(key, value, "command line")
    if values["epsilon_end"] > values["epsilon_start"]:
        raise ConfigError("epsilon_end must not exceed epsilon_start")
    if values["replay_size"] < values["batch"]:
        raise ConfigError("replay_size must be at least the batch size")
    return TrainConfig(**values)


def to_yaml(config: TrainConfig, extra: dict[str, Any] | None = None) -> str:
    """``config.yaml`` of a run folder: every resolved option, then ``extra`` (versions, ...)."""
    import yaml

    data = dict(config.as_dict())
    if extra:
        data.update(extra)
    return yaml.safe_dump(data, sort_keys=False)
