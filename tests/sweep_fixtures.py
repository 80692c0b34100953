"""Tiny specs and budgets for the sweep's tests (a run takes seconds)."""

from __future__ import annotations

from pathlib import Path

from agent_fixtures import CORRIDOR

TINY = CORRIDOR.replace('name "corridor"', 'name "tiny"').replace("a . . . b", "a . b").replace(
    "start (0, 2)", "start (0, 1)")
"""Three cells, a and b at the ends: the greedy policy follows the optimal cycle after 1,600-2,400 steps."""

INFEASIBLE = TINY.replace('name "tiny"', 'name "never b"').replace("task G F (a & F b)",
                                                                  "task G F (a & F b)\nhard G !b")
"""The task needs b, a hard norm forbids it: parses, but training refuses it (the spec is infeasible)."""

OPTIONS = {"num_envs": 8, "learning_starts": 200, "eval_every": 400, "eval_episodes": 4, "max_env_steps": 3000,
           "epsilon_decay_steps": 1000, "device": "cpu"}
"""Options that keep a run of TINY to a few seconds."""

SETS = [arg for key, value in OPTIONS.items() for arg in ("--set", f"{key}={value}")]
"""OPTIONS as ``ethiplan sweep`` arguments."""


def write_spec(folder: Path, name: str = "tiny", text: str = TINY) -> Path:
    path = folder / f"{name}.eth"
    path.write_text(text, encoding="utf-8")
    return path
