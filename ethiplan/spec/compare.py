"""When two specs describe the same model: the one rule of "same spec" (:func:`spec_differences`).

A trained policy depends on the map, the start, the labels, the actions, the
motion and observation models, the task, the norms and the rewards
(:data:`MODEL_FIELDS`). The name, the comments, the layout and the
``training`` section do not change the model: a run's own options are in its
``config.yaml``. Evaluating a run (:func:`ethiplan.runs.open_run`) and
resuming one (:func:`ethiplan.runs.resume_run`) both use this rule.
"""

from __future__ import annotations

from typing import Any

from ethiplan.spec.model import Spec

MODEL_FIELDS = ("grid", "start", "labels", "actions", "motion", "observation", "task", "hard", "soft", "rewards")
"""The sections of a spec a trained policy depends on (compared by :func:`spec_differences`)."""


def _model_view(spec: Spec, name: str) -> Any:
    # Source spans differ between two files with the same content: compare the values only.
    value = getattr(spec, name)
    if name == "labels":
        return tuple((label.name, label.regions) for label in value)
    if name == "task":
        return value.text
    if name == "hard":
        return tuple(h.text for h in value)
    if name == "soft":
        return tuple((s.label, s.reward) for s in value)
    return value


def spec_differences(a: Spec, b: Spec) -> list[str]:
    """The :data:`MODEL_FIELDS` in which two specs differ, in that order (empty: the same model)."""
    return [name for name in MODEL_FIELDS if _model_view(a, name) != _model_view(b, name)]
