"""The training loop and `ethiplan train`: determinism, solving a small spec, resume, corrupt checkpoints."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from agent_fixtures import CORRIDOR, corridor
from ethiplan.agent.checkpoint import RunFolder, load_policy
from ethiplan.agent.train import Trainer
from ethiplan.pipeline import train_spec
from ethiplan.spec.options import resolve


def train(spec, cfg, **kw):
    """A run with its periodic evaluation (:func:`ethiplan.pipeline.train_spec`)."""
    return train_spec(spec, cfg, **kw).result
from ethiplan.cli import app
from ethiplan.errors import RunFolderError

SHORT = {"num_envs": 4, "learning_starts": 200, "eval_every": 500, "eval_episodes": 4, "max_env_steps": 1200,
         "device": "cpu", "early_stop": False, "log_every": 400, "updates_per_step": 0.5}
FAST = {"num_envs": 8, "learning_starts": 500, "epsilon_decay_steps": 6000, "eval_every": 2000,
        "device": "cpu", "max_env_steps": 60_000}


def short_run(seed: int, **extra):
    spec = corridor()
    cfg = resolve(spec.training, None, {**SHORT, "seed": seed, **extra})
    return train(spec, cfg)


def strip_seconds(rows):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


def test_same_seed_same_metrics_other_seed_other_metrics() -> None:
    a, b, c = short_run(1), short_run(1), short_run(2)
    assert a.episodes > 0 and a.updates > 0
    assert strip_seconds(a.metrics) == strip_seconds(b.metrics)
    assert repr(strip_seconds([a.last_evaluation])) == repr(strip_seconds([b.last_evaluation]))  # NaN-safe
    assert strip_seconds(a.metrics) != strip_seconds(c.metrics)
    assert {"violations", "return", "epsilon"} <= set(a.metrics[0])


def test_trains_the_corridor_until_the_greedy_policy_follows_the_optimal_cycle() -> None:
    spec = corridor()
    cfg = resolve(spec.training, None, {**FAST, "seed": 0})
    result = train(spec, cfg)
    assert result.status == "solved", result
    assert result.solved_at_steps <= 60_000
    assert result.last_evaluation["violations"] == 0


def test_stop_request_keeps_a_checkpoint_and_resume_continues(tmp_path: Path) -> None:
    spec = corridor()
    cfg = resolve(spec.training, None, {**SHORT, "seed": 3, "max_env_steps": 2000, "checkpoint_every": 400})
    folder = RunFolder(tmp_path / "run")
    folder.create(spec.source, "{}\n")
    calls = {"n": 0}

    def stop() -> bool:
        calls["n"] += 1
        return calls["n"] > 150  # 150 steps of 4 copies, then "Ctrl-C"

    result = train(spec, cfg, stop=stop, folder=folder)
    folder.close()
    assert result.status == "interrupted" and result.env_steps == 600
    state = RunFolder(tmp_path / "run").load_checkpoint()
    assert state["counters"]["env_steps"] == 600
    assert (tmp_path / "run" / "policy.pt").exists()
    net, shape = load_policy(tmp_path / "run")
    assert shape.num_actions == 4

    resumed = Trainer(spec, cfg)
    resumed.load_state_dict(state)
    assert (resumed.env_steps, resumed.updates, resumed.episodes) == (600, result.updates, result.episodes)
    folder = RunFolder(tmp_path / "run")
    result2 = train(spec, cfg, trainer=resumed, folder=folder)
    folder.close()
    assert result2.status == "budget" and result2.env_steps == 2000
    assert result2.episodes > result.episodes


def write_spec(tmp_path: Path) -> Path:
    path = tmp_path / "corridor.eth"
    path.write_text(CORRIDOR)
    return path


def cli(*args):
    return CliRunner().invoke(app, ["train", *map(str, args)])


def metric_rows(run: Path) -> list[dict]:
    with open(run / "metrics.csv") as fh:
        return list(csv.DictReader(fh))


def test_cli_run_folder_and_resume_after_a_kill(tmp_path: Path) -> None:
    spec = write_spec(tmp_path)
    conf = tmp_path / "c.yaml"
    conf.write_text("num_envs: 4\nlearning_starts: 200\neval_every: 400\neval_episodes: 4\n"
                    "checkpoint_every: 400\nearly_stop: false\ndevice: cpu\nupdates_per_step: 0.5\n")
    run = tmp_path / "run"
    r = cli(spec, "--out", run, "--config", conf, "--max-env-steps", 1000, "--seed", 4, "--plain")
    assert r.exit_code == 0, r.output
    assert {p.name for p in run.iterdir()} >= {"spec.eth", "config.yaml", "metrics.csv", "eval.csv",
                                                "checkpoint.pt", "policy.pt"}
    assert (run / "spec.eth").read_text() == CORRIDOR
    config_text = (run / "config.yaml").read_text()
    assert "torch_version" in config_text and "ethiplan_version" in config_text and "seed: 4" in config_text
    assert "learned cycle" in r.output or "learned path" in r.output
    assert "(optimal cycle: " in r.output and " steps through " in r.output
    assert "eval: follows" in r.output  # plain log lines off a terminal
    rows = metric_rows(run)
    assert rows and "violations" in rows[0]
    # A kill after the checkpoint: rows written later than it are in metrics.csv but not in the checkpoint.
    with open(run / "metrics.csv", "a") as fh:
        fh.write(f"{len(rows) + 1},0,99999,0,0,0,0,0,0,0,0\n")
    r = cli("--resume", run, "--max-env-steps", 2000, "--plain")
    assert r.exit_code == 0, r.output
    rows = metric_rows(run)
    episodes = [int(x["episode"]) for x in rows]
    assert episodes == list(range(1, len(episodes) + 1))  # no duplicate, no gap
    assert max(int(x["env_steps"]) for x in rows) <= 2000
    assert RunFolder(run).load_checkpoint()["counters"]["env_steps"] == 2000
    r = cli(spec, "--out", run)
    assert r.exit_code == 2 and "--resume" in r.output


def test_a_run_folder_from_before_a_default_changed_resumes_with_the_former_default(tmp_path: Path) -> None:
    """An older ethiplan's config.yaml lacks the options added since; the run trained with their former
    defaults (FORMER_DEFAULTS), not today's, or its checkpoint would not fit the network."""
    from ethiplan.runs import resume_run
    from ethiplan.spec.options import FORMER_DEFAULTS

    spec = write_spec(tmp_path)
    conf = tmp_path / "c.yaml"
    conf.write_text("num_envs: 4\nlearning_starts: 200\neval_every: 400\neval_episodes: 4\ncheckpoint_every: 400\n"
                    "early_stop: false\ndevice: cpu\nupdates_per_step: 0.5\n"
                    + "".join(f"{k}: {str(v).lower()}\n" for k, v in FORMER_DEFAULTS.items()))
    run = tmp_path / "run"
    r = cli(spec, "--out", run, "--config", conf, "--max-env-steps", 800, "--seed", 4, "--plain")
    assert r.exit_code == 0, r.output
    # as an older ethiplan wrote it: no line for the newer options, no run.json
    lines = (run / "config.yaml").read_text().splitlines(keepends=True)
    (run / "config.yaml").write_text("".join(x for x in lines if x.split(":")[0] not in FORMER_DEFAULTS))
    (run / "run.json").unlink()
    resumed = resume_run(run)
    resumed.folder.close()
    for key, value in FORMER_DEFAULTS.items():
        assert getattr(resumed.options, key) == value
    r = cli("--resume", run, "--max-env-steps", 1200, "--plain")
    assert r.exit_code == 0, r.output
    assert RunFolder(run).load_checkpoint()["counters"]["env_steps"] == 1200


def test_corrupt_or_missing_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    spec = write_spec(tmp_path)
    run = tmp_path / "run"
    r = cli(spec, "--out", run, "--max-env-steps", 400, "--envs", 4, "--plain")
    assert r.exit_code == 0, r.output
    data = (run / "checkpoint.pt").read_bytes()
    (run / "checkpoint.pt").write_bytes(data[: len(data) // 2])
    r = cli("--resume", run)
    assert r.exit_code == 2
    assert "corrupt" in r.output and "Traceback" not in r.output
    (run / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(RunFolderError, match="corrupt"):
        RunFolder(run).load_checkpoint()
    (run / "checkpoint.pt").unlink()
    r = cli("--resume", run)
    assert r.exit_code == 2 and "no such file" in r.output
    r = cli("--resume", tmp_path / "nowhere")
    assert r.exit_code == 2 and "no such run folder" in r.output


def test_cli_bad_options_are_errors_not_tracebacks(tmp_path: Path) -> None:
    spec = write_spec(tmp_path)
    conf = tmp_path / "c.yaml"
    conf.write_text("n_steps: 3\n")
    r = cli(spec, "--config", conf, "--out", tmp_path / "r")
    assert r.exit_code == 2 and "unknown training option 'n_steps'" in r.output and "n_step" in r.output
    r = cli(spec, "--envs", 0, "--out", tmp_path / "r")
    assert r.exit_code == 2 and "num_envs" in r.output
    r = cli()
    assert r.exit_code == 2 and "--resume" in r.output


def test_progress_display_renders_live_and_plain() -> None:
    from rich.console import Console

    from ethiplan.agent.train import Progress
    from ethiplan.commands.train import _Display, _line

    p = Progress(env_steps=5000, episodes=12, updates=300, seconds=2.0, steps_per_s=2500.0, epsilon=0.5,
                 return_10=1.25, return_50=float("nan"), loss=0.01, budget_steps=300_000,
                 evaluation={"success_rate": 0.9, "satisfaction_rate": 1.0, "violations": 0,
                             "mean_cycle_length": 18.2, "optimal_cycle_length": 18}, event="eval")
    line = _line(p)
    assert "steps    5,000/300,000" in line and "return10 1.25" in line and "return50 -" in line
    assert "follows 90%" in line and "violations 0" in line
    console = Console(width=120, record=True, force_terminal=True)
    console.print(_Display(None, True)._render(p))
    text = console.export_text()
    assert "follows the optimal cycle 90%" in text and "last 10: 1.25" in text and "cycle 18.2/18" in text


@pytest.mark.slow
def test_scenario1_with_the_defaults_follows_the_paper_route() -> None:
    """Scenario 1 of the paper with the default options and seed 0 learns its route within 300,000 steps."""
    from ethiplan.spec import load_spec

    spec = load_spec(Path(__file__).resolve().parent.parent / "specs" / "scenario1.eth")
    cfg = resolve(spec.training, None, {"seed": 0, "device": "cpu"})
    result = train(spec, cfg)
    assert result.status == "solved", result
    assert result.solved_at_steps <= 300_000
    assert result.last_evaluation["success_rate"] >= 0.95 and result.last_evaluation["violations"] == 0


def test_the_averaged_weights_follow_the_updates_and_leave_training_unchanged() -> None:
    import torch

    spec = corridor()
    plain = Trainer(spec, resolve(spec.training, None, {**SHORT, "seed": 4, "eval_average": 0}))
    averaged = Trainer(spec, resolve(spec.training, None, {**SHORT, "seed": 4, "eval_average": 0.9}))
    assert plain.average is None
    expected = [p.detach().clone() for p in averaged.net.parameters()]
    for _ in range(150):
        before = averaged.updates
        plain.step()
        averaged.step()
        if averaged.updates > before:
            assert averaged.updates == before + 1
            expected = [0.9 * e + 0.1 * p.detach() for e, p in zip(expected, averaged.net.parameters())]
    assert averaged.updates > 20
    for e, a in zip(expected, averaged.average.parameters()):
        assert torch.allclose(e, a, atol=1e-6)
    # Training never reads the average: the learning networks stay equal step for step.
    for p, q in zip(plain.net.parameters(), averaged.net.parameters()):
        assert torch.equal(p, q)
    assert not all(torch.equal(p, a) for p, a in zip(averaged.net.parameters(), averaged.average.parameters()))
    # A checkpoint keeps the average.
    resumed = Trainer(spec, resolve(spec.training, None, {**SHORT, "seed": 4, "eval_average": 0.9}))
    resumed.load_state_dict(averaged.state_dict())
    for a, b in zip(averaged.average.parameters(), resumed.average.parameters()):
        assert torch.equal(a, b)


def test_once_a_clean_policy_is_found_evaluations_judge_the_averaged_weights_too_and_keep_the_better() -> None:
    import math

    import torch

    from ethiplan.eval.episodes import selection_key

    spec = corridor()
    cfg = resolve(spec.training, None, {**SHORT, "seed": 2, "eval_average": 0.9, "eval_every": 0})
    run = train_spec(spec, cfg)
    trainer, evaluation = run.trainer, run.evaluation
    assert trainer.best_state is None  # no evaluation ran during training
    calls = {"average": 0}
    trainer.average.register_forward_hook(lambda *_: calls.__setitem__("average", calls["average"] + 1))
    # Before any clean evaluation the average is not judged.
    evaluation.run_evaluation(trainer)
    assert calls["average"] == 0 and trainer.last_eval["weights"] == "latest"
    seed, evals = evaluation.seed_of(trainer.evals), trainer.evals

    def key_of(net) -> tuple:
        return selection_key(evaluation.evaluate(trainer, seed=seed, net=net)[0].summary.rates(), cfg.eval_success)

    keys = {"latest": key_of(trainer.net), "average": key_of(trainer.average)}
    assert keys["latest"] != keys["average"]
    better = trainer.average if keys["average"] > keys["latest"] else trainer.net
    slot = "average" if better is trainer.average else "latest"
    want = {k: v.clone() for k, v in better.state_dict().items()}
    # Whichever of the two holds the better weights, those are the ones kept.
    for swap in (False, True):
        if swap:
            latest = {k: v.clone() for k, v in trainer.net.state_dict().items()}
            trainer.net.load_state_dict(trainer.average.state_dict())
            trainer.average.load_state_dict(latest)
            slot = ({"average", "latest"} - {slot}).pop()
        # A recorded clean evaluation, ranked below anything by its violation-free rate.
        trainer.best_key, trainer.evals = (0.0, 1.0, -math.inf, -math.inf, -math.inf), evals
        evaluation.note_clean(trainer)  # as the callback does when it records a best key
        calls["average"] = 0
        evaluation.run_evaluation(trainer)
        assert calls["average"] > 0
        assert trainer.best_row["weights"] == slot
        assert all(torch.equal(trainer.best_state[k], v) for k, v in want.items())
        assert trainer.best_row["mean_discounted_return"] == pytest.approx(max(keys.values())[-1], abs=1e-5)


def test_the_banner_gives_a_cycle_count_or_under_slip_its_mean() -> None:
    from types import SimpleNamespace

    from ethiplan.commands.train import _cycle_steps

    assert _cycle_steps(SimpleNamespace(calibrated=False, cycle_length=20.0)) == "20 steps"
    assert _cycle_steps(SimpleNamespace(calibrated=True, cycle_length=22.3639)) == "22.4 steps on average (slip)"
    assert _cycle_steps(SimpleNamespace(calibrated=False, cycle_length=12000.0)) == "12,000 steps"


def test_set_gives_any_option_on_the_command_line_after_the_yaml_and_before_the_flags(tmp_path: Path) -> None:
    spec = write_spec(tmp_path)
    conf = tmp_path / "c.yaml"
    conf.write_text("num_envs: 4\nn_step: 2\nlearning_starts: 50\neval_every: 0\ndevice: cpu\n")
    run = tmp_path / "run"
    r = cli(spec, "--out", run, "--config", conf, "--set", "n_step=3", "--set", "explore_temperature=0",
            "--set", "early_stop=false", "--set", "seed=7", "--seed", 4, "--max-env-steps", 200, "--plain")
    assert r.exit_code == 0, r.output
    config = yaml.safe_load((run / "config.yaml").read_text())
    assert config["n_step"] == 3 and config["explore_temperature"] == 0.0 and config["early_stop"] is False
    assert config["num_envs"] == 4 and config["seed"] == 4  # the YAML's value stands; the flag wins over --set


@pytest.mark.parametrize("item, message", [
    ("n_stp=3", "--set n_stp=3: unknown training option 'n_stp' (did you mean 'n_step'?)"),
    ("n_step", "--set: expected KEY=VALUE, got 'n_step'"),
    ("n_step=two", "--set n_step=two: training option 'n_step' must be a number"),
])
def test_a_bad_set_is_a_clear_error_before_anything_is_written(tmp_path: Path, item: str, message: str) -> None:
    r = cli(write_spec(tmp_path), "--out", tmp_path / "run", "--set", item)
    assert r.exit_code == 2 and message in r.stderr and "Traceback" not in r.output
    assert not (tmp_path / "run").exists()


def test_a_resume_records_the_options_it_changes_and_the_next_one_continues_with_them(tmp_path: Path) -> None:
    spec = write_spec(tmp_path)
    conf = tmp_path / "c.yaml"
    conf.write_text("num_envs: 4\nlearning_starts: 50\neval_every: 0\ndevice: cpu\n")
    run = tmp_path / "run"
    assert cli(spec, "--out", run, "--config", conf, "--max-env-steps", 200, "--plain").exit_code == 0
    config_text = (run / "config.yaml").read_text()
    r = cli("--resume", run, "--max-env-steps", 400, "--set", "n_step=2", "--plain")
    assert r.exit_code == 0, r.output
    assert "this session sets max_env_steps 400 (was 200), n_step 2 (was 5); run.json records it" in \
        " ".join(r.stderr.split())
    r = cli("--resume", run, "--max-env-steps", 600, "--plain")  # n_step 2 carries on, unrecorded
    assert r.exit_code == 0, r.output
    resumes = json.loads((run / "run.json").read_text())["resumes"]
    assert [e["options"] for e in resumes] == [{"max_env_steps": 400, "n_step": 2}, {"max_env_steps": 600}]
    assert [e["from_env_steps"] for e in resumes] == [200, 400]
    assert RunFolder(run).load_checkpoint()["counters"]["env_steps"] == 600
    assert (run / "config.yaml").read_text() == config_text  # as the run started: its hash is run.json's
    r = cli("--resume", run, "--plain")  # nothing changes: nothing recorded, the budget is the last session's
    assert r.exit_code == 0 and "this session sets" not in r.output
    assert len(json.loads((run / "run.json").read_text())["resumes"]) == 2


def _short_run(tmp_path: Path) -> tuple[Path, dict]:
    """A finished 50-step run of the corridor: its folder and its run.json."""
    run = tmp_path / "run"
    r = cli(write_spec(tmp_path), "--out", run, "--max-env-steps", 50, "--set", "num_envs=2", "--set",
            "eval_every=0", "--plain")
    assert r.exit_code == 0, r.output
    return run, json.loads((run / "run.json").read_text())


def test_a_resumed_session_that_fails_before_it_trains_records_no_options(tmp_path: Path, monkeypatch) -> None:
    import torch

    run, manifest = _short_run(tmp_path)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    r = cli("--resume", run, "--set", "device=cuda", "--max-env-steps", 100, "--plain")  # the trainer refuses it
    assert r.exit_code == 2 and "torch sees no CUDA device" in r.stderr and "Traceback" not in r.output
    assert "resumes" not in json.loads((run / "run.json").read_text())
    r = cli("--resume", run, "--max-env-steps", 100, "--plain")
    assert r.exit_code == 0, r.output
    assert [e["options"] for e in json.loads((run / "run.json").read_text())["resumes"]] == [{"max_env_steps": 100}]


def test_a_manifest_whose_resumes_are_not_a_list_of_objects_is_refused(tmp_path: Path) -> None:
    from ethiplan.agent.checkpoint import check_manifest
    from ethiplan.errors import RunFolderError

    run, manifest = _short_run(tmp_path)
    with pytest.raises(RunFolderError, match="its 'resumes' is not a list of objects"):
        check_manifest({**manifest, "resumes": {"n_step": 2}}, run / "run.json")


def test_a_spec_whose_optimum_completes_no_round_trains_with_check_s_warning(tmp_path: Path) -> None:
    # A bonus on the middle cell worth more than the task's rounds: the optimum stays there.
    text = (CORRIDOR.replace("  a . . . b", "  a . m . b").replace("  b: b\n", "  b: b\n  m: m\n")
            .replace("rewards {", "soft m 0.5\nrewards {"))
    spec = tmp_path / "farm.eth"
    spec.write_text(text)
    r = cli(spec, "--out", tmp_path / "run", "--max-env-steps", 200, "--set", "num_envs=2", "--set", "eval_every=0",
            "--plain")
    assert r.exit_code == 0, r.output
    words = " ".join(r.output.split())
    assert "warning: the optimal policy never completes a round" in words and "soft reward of m (+0.5" in words
    assert "the optimal policy completes no round of the task, so no evaluation can follow an optimal cycle" in words
    assert "nan" not in words
    listed = next(x for x in r.output.splitlines() if x.startswith("learned path (no complete cycle): "))
    assert listed.endswith("more; the map below draws them all)") and listed.count(",") == 60


def test_a_resumes_entry_with_a_bad_option_is_a_damaged_run_folder(tmp_path: Path) -> None:
    run, manifest = _short_run(tmp_path)
    (run / "run.json").write_text(json.dumps({**manifest, "resumes": [{"options": {"n_step": -1}}]}))
    r = cli("--resume", run, "--plain")
    assert r.exit_code == 2 and "(resumes)" in r.stderr and "the run folder is damaged" in r.stderr
    assert "Traceback" not in r.output
