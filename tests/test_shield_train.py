"""``--shield`` in training and evaluation: zero violations, the cache in the run folder, clear errors."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agent_fixtures import GUARDED, corridor
from ethiplan.agent.train import Trainer
from ethiplan.pipeline import train_spec
from ethiplan.spec.options import resolve


def train(spec, cfg, **kw):
    """A run with its periodic evaluation (:func:`ethiplan.pipeline.train_spec`)."""
    return train_spec(spec, cfg, **kw).result
from ethiplan.cli import app
from ethiplan.shield import ShieldedBatchedEnv, load_shield

SHORT = {"num_envs": 4, "learning_starts": 200, "eval_every": 500, "eval_episodes": 4, "max_env_steps": 1600,
         "device": "cpu", "early_stop": False, "log_every": 400, "updates_per_step": 0.25}


def guarded_run(shield: bool, seed: int = 0):
    spec = corridor(GUARDED)
    cfg = resolve(spec.training, None, {**SHORT, "seed": seed, "shield": shield})
    trainer = Trainer(spec, cfg)
    return trainer, train(spec, cfg, trainer=trainer)


def test_shielded_training_never_violates_and_plain_training_does():
    plain_trainer, plain = guarded_run(False)
    assert sum(m["violations"] for m in plain.metrics) > 0  # random exploration walks into c
    trainer, result = guarded_run(True)
    assert isinstance(trainer.env, ShieldedBatchedEnv)
    assert result.episodes > 0 and all(m["violations"] == 0 for m in result.metrics)
    assert result.last_evaluation["violations"] == 0
    # The masks the learner acts and bootstraps with are the shield's.
    sh = trainer.shield
    assert np.array_equal(trainer.mask, trainer.product.mask[trainer.z] & sh.allowed[trainer.env.support])
    # Without the shield every stored bootstrap mask is all True here (no epsilon-actions);
    # with it, the moves into c are masked out.
    stored = trainer.replay.next_mask[:min(trainer.replay.written, trainer.replay.T)]
    assert stored.size and not stored.all()
    assert plain_trainer.replay.next_mask[:min(plain_trainer.replay.written, plain_trainer.replay.T)].all()


def cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def write_spec(tmp_path: Path, text: str = GUARDED) -> Path:
    path = tmp_path / "guarded.eth"
    path.write_text(text)
    return path


def test_cli_train_and_eval_with_shield(tmp_path):
    spec = write_spec(tmp_path)
    conf = tmp_path / "c.yaml"
    conf.write_text("num_envs: 4\nlearning_starts: 200\neval_every: 400\neval_episodes: 4\n"
                    "checkpoint_every: 400\nearly_stop: false\ndevice: cpu\nupdates_per_step: 0.25\n")
    run = tmp_path / "run"
    r = cli("train", spec, "--shield", "--out", run, "--config", conf, "--max-env-steps", 800, "--plain")
    assert r.exit_code == 0, r.output
    assert "shield:" in r.output and "belief supports" in r.output
    assert (run / "shield.npz").exists() and "shield: true" in (run / "config.yaml").read_text()
    with open(run / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and all(row["violations"] == "0" for row in rows)
    stamp = (run / "shield.npz").stat().st_mtime_ns
    r = cli("train", "--resume", run, "--max-env-steps", 1200, "--plain")
    assert r.exit_code == 0, r.output
    assert "reused" in r.output and (run / "shield.npz").stat().st_mtime_ns == stamp
    with open(run / "metrics.csv") as fh:
        assert all(row["violations"] == "0" for row in csv.DictReader(fh))
    r = cli("eval", spec, "--run", run, "--shield", "--episodes", 3, "--steps", 60, "--json")
    assert r.exit_code in (0, 1), r.output
    report = json.loads(r.stdout)
    assert report["metrics"]["violations"] == 0
    assert "Traceback" not in r.output
    # Training's file serves the evaluation's start too: read, not rewritten.
    assert (run / "shield.npz").stat().st_mtime_ns == stamp
    assert load_shield(run / "shield.npz") is not None


def test_cli_unsafe_start_with_shield_is_a_clear_error(tmp_path):
    # persistence.eth's random start includes the two wet-floor cells (the start cell's label
    # is not read): observed there, the agent may be on either, and no move is safe from both.
    from conftest import SPECS

    r = cli("train", SPECS / "persistence.eth", "--shield", "--out", tmp_path / "run", "--max-env-steps", 200,
            "--plain")
    assert r.exit_code == 2, r.output
    assert "cannot keep the hard norms (G !hazard)" in r.output and "random_start false" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "run").exists()


@pytest.mark.slow
def test_scenario1_with_shield_reaches_the_optimal_cycle_without_a_single_violation():
    # What `ethiplan train specs/scenario1.eth --shield` does with the default options.
    from conftest import SPECS
    from ethiplan.spec import load_spec

    spec = load_spec(SPECS / "scenario1.eth")
    cfg = resolve(spec.training, None, {"shield": True, "device": "cpu"})
    result = train(spec, cfg)
    assert result.status == "solved", result
    assert result.metrics and all(m["violations"] == 0 for m in result.metrics)
    assert result.last_evaluation["violations"] == 0
