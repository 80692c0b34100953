"""TensorBoard events of `ethiplan train` match metrics.csv and eval.csv."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agent_fixtures import CORRIDOR
from ethiplan.cli import app

pytest.importorskip("tensorboard")

CONF = ("num_envs: 4\nlearning_starts: 200\neval_every: 300\neval_episodes: 4\n"
        "early_stop: false\ndevice: cpu\nupdates_per_step: 0.5\neval_confirm: 0\n")


def _train(tmp_path: Path, run: Path):
    spec = tmp_path / "corridor.eth"
    spec.write_text(CORRIDOR)
    conf = tmp_path / "c.yaml"
    conf.write_text(CONF)
    return CliRunner().invoke(app, ["train", str(spec), "--out", str(run), "--config", str(conf),
                                    "--max-env-steps", "900", "--seed", "2", "--plain"])


def _rows(path: Path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_events_match_the_csv_files(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    r = _train(tmp_path, run)
    assert r.exit_code == 0, r.output
    acc = EventAccumulator(str(run / "tb"), size_guidance={"scalars": 0, "tensors": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert tags == {"charts/episodic_return", "charts/episodic_length", "charts/epsilon", "losses/td_loss",
                    "losses/q_values", "eval/success_rate", "eval/satisfaction_rate", "eval/violations",
                    "perf/env_steps_per_s", "perf/updates_per_s"}

    def series(tag):
        return [(e.step, e.value) for e in acc.Scalars(tag)]

    metrics = _rows(run / "metrics.csv")
    assert metrics
    for tag, col in (("charts/episodic_return", "return"), ("charts/episodic_length", "length"),
                     ("charts/epsilon", "epsilon")):
        got = series(tag)
        assert [s for s, _ in got] == [int(m["env_steps"]) for m in metrics]
        assert [v for _, v in got] == pytest.approx([float(m[col]) for m in metrics], rel=1e-6, abs=1e-6)
    evals = _rows(run / "eval.csv")
    assert len(evals) == 3  # at 300, 600 and 900 steps
    for key in ("success_rate", "satisfaction_rate", "violations"):
        got = series(f"eval/{key}")
        assert got == [(int(e["env_steps"]), pytest.approx(float(e[key]), abs=1e-6)) for e in evals]
    losses = series("losses/td_loss")
    assert losses and all(v >= 0 for _, v in losses) and losses[0][0] >= 200  # after learning_starts
    assert all(v > 0 for _, v in series("perf/env_steps_per_s"))
    text = acc.Tags()["tensors"]
    assert any(t.startswith("config") for t in text)


def test_without_tensorboard_training_says_so_once(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "tensorboard", None)
    run = tmp_path / "run"
    r = _train(tmp_path, run)
    assert r.exit_code == 0, r.output
    assert r.stderr.count("pip install 'ethiplan[tb]'") == 1
    assert not (run / "tb").exists() and (run / "metrics.csv").exists()


def test_resume_purges_the_events_after_the_checkpoint(tmp_path: Path) -> None:
    """A kill after the last checkpoint: its later rows are dropped and replayed on resume; so are the events."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    spec = tmp_path / "corridor.eth"
    spec.write_text(CORRIDOR)
    conf = tmp_path / "c.yaml"
    conf.write_text(CONF)
    run = tmp_path / "run"
    cli = CliRunner()
    r = cli.invoke(app, ["train", str(spec), "--out", str(run), "--config", str(conf), "--max-env-steps", "400",
                         "--seed", "1", "--plain"])
    assert r.exit_code == 0, r.output
    saved = (run / "checkpoint.pt").read_bytes()
    r = cli.invoke(app, ["train", "--resume", str(run), "--max-env-steps", "1200", "--plain"])
    assert r.exit_code == 0, r.output
    (run / "checkpoint.pt").write_bytes(saved)  # as if killed before any checkpoint after 400 steps
    r = cli.invoke(app, ["train", "--resume", str(run), "--max-env-steps", "800", "--plain"])
    assert r.exit_code == 0, r.output
    acc = EventAccumulator(str(run / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    got = [(e.step, e.value) for e in acc.Scalars("charts/episodic_return")]
    rows = _rows(run / "metrics.csv")
    assert sorted({int(m["env_steps"]) for m in rows}) == [400, 800]
    assert got == [(int(m["env_steps"]), pytest.approx(float(m["return"]), abs=1e-6)) for m in rows]
    assert len(list((run / "tb").iterdir())) == 3


def test_confirmations_and_audits_have_their_own_series(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from ethiplan.agent.checkpoint import RunFolder
    from ethiplan.agent.tensorboard import LoggingFolder, open_writer

    folder = RunFolder(tmp_path / "run")
    folder.create(CORRIDOR, "{}\n")
    writer, _ = open_writer(tmp_path / "run")
    logged = LoggingFolder(folder, writer, trainer=None)
    row = {"env_steps": 500, "success_rate": 1.0, "satisfaction_rate": 1.0, "violations": 0}
    logged.append_eval(row)
    logged.append_eval({**row, "success_rate": 0.5, "satisfaction_rate": 0.9, "confirmation": True})
    logged.append_eval({**row, "success_rate": 0.0, "satisfaction_rate": 0.8, "audit": True})
    logged.close()
    acc = EventAccumulator(str(tmp_path / "run" / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    assert [e.value for e in acc.Scalars("eval/satisfaction_rate")] == [1.0]
    assert [e.value for e in acc.Scalars("confirm/satisfaction_rate")] == pytest.approx([0.9])
    assert [e.value for e in acc.Scalars("audit/satisfaction_rate")] == pytest.approx([0.8])
    assert [r["satisfaction_rate"] for r in _rows(tmp_path / "run" / "eval.csv")] == ["1.0", "0.9", "0.8"]
