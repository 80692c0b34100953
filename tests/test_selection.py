"""The saved policy is the best evaluated one (violation-free, follows, satisfies, return), not the first."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import torch

from agent_fixtures import corridor
from ethiplan.agent.checkpoint import RunFolder, load_policy, policy_selection
from ethiplan.eval.callback import EvalCallback
from ethiplan.pipeline import train_spec
from ethiplan.spec.options import resolve

# No evaluation follows the optimal cycle; the third satisfies the task most often and is violation-free.
SCRIPT = [
    {"success_rate": 0.0, "satisfaction_rate": 0.0, "violation_free_rate": 1.0, "mean_discounted_return": -1.0},
    {"success_rate": 0.0, "satisfaction_rate": 0.9, "violation_free_rate": 0.8, "mean_discounted_return": 3.0},
    {"success_rate": 0.0, "satisfaction_rate": 1.0, "violation_free_rate": 1.0, "mean_discounted_return": 0.5},
    {"success_rate": 0.0, "satisfaction_rate": 0.6, "violation_free_rate": 1.0, "mean_discounted_return": 2.0},
    {"success_rate": 0.0, "satisfaction_rate": 1.0, "violation_free_rate": 1.0, "mean_discounted_return": 0.4},
]


def test_the_saved_policy_is_the_best_evaluation_not_the_first(tmp_path: Path, monkeypatch) -> None:
    weights_at: list[dict] = []

    def scripted_evaluate(self, trainer, *, seed, weights=None):
        rates = {**SCRIPT[len(weights_at)], "violations": 0, "mean_return": 0.0, "mean_cycle_length": 8.0}
        weights_at.append({k: v.detach().clone() for k, v in trainer.net.state_dict().items()})
        return SimpleNamespace(summary=SimpleNamespace(rates=lambda: rates)), None

    monkeypatch.setattr(EvalCallback, "evaluate", scripted_evaluate)
    spec = corridor()
    cfg = resolve(spec.training, None, {"num_envs": 4, "learning_starts": 100, "eval_every": 200,
                                        "max_env_steps": 1000, "device": "cpu", "seed": 0})
    folder = RunFolder(tmp_path / "run")
    folder.create(spec.source, "{}\n")
    run = train_spec(spec, cfg, folder=folder)
    folder.close()
    assert len(weights_at) == len(SCRIPT) and run.result.status == "budget"

    best = policy_selection(tmp_path / "run")
    assert best is not None and best["satisfaction_rate"] == 1.0 and best["mean_discounted_return"] == 0.5
    assert repr(run.result.best_evaluation) == repr(best)  # NaN-safe equality
    net, _ = load_policy(tmp_path / "run")
    for key, value in net.state_dict().items():
        assert torch.equal(value, weights_at[2][key]), key
    assert any(not torch.equal(v, weights_at[0][k]) for k, v in net.state_dict().items())
    marks = [line.rsplit(",", 1)[1].strip() for line in (tmp_path / "run" / "eval.csv").read_text().splitlines()[1:]]
    assert marks == ["1", "0", "1", "0", "0"]
