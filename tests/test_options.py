"""The one options table and the library entry points: one validator, one default, compile_spec, runs, train's flags."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from typer.testing import CliRunner

import ethiplan.compile as compile_module
from agent_fixtures import CORRIDOR, corridor
from ethiplan.cli import app
from ethiplan.compile import compile_spec
from ethiplan.envs.batched import BatchedProductEnv, resolve_options
from ethiplan.envs.gym_env import ProductEnv
from ethiplan.errors import ConfigError, RunFolderError, SpecError
from ethiplan.runs import create_run, open_run, resume_run
from ethiplan.spec import parse_spec
from ethiplan.spec.options import (DEFAULTS, FIELDS, SPEC_OPTIONS, TEACHER_MARGIN, check_option, defaults, load_yaml,
                                   resolve)

# (option, value as written in a spec / a YAML file / on the command line, expected message)
BAD = [
    ("seed", "-1", "training option 'seed' must be at least 0, got -1"),
    ("steps", "0", "training option 'steps' must be at least 1, got 0"),
    ("episodes", "2.5", "training option 'episodes' must be an integer, got 2.5"),
]


def cli(*args):
    return CliRunner().invoke(app, ["train", *map(str, args)])


@pytest.mark.parametrize("key,text,message", BAD)
def test_one_validator_the_same_message_from_the_spec_the_yaml_file_and_the_command_line(
        tmp_path: Path, key: str, text: str, message: str) -> None:
    spec_text = CORRIDOR.replace("  steps 100\n", f"  {key} {text}\n")
    with pytest.raises(SpecError) as info:
        parse_spec(spec_text, "bad.eth")
    assert info.value.message == message
    yaml = tmp_path / "c.yaml"
    yaml.write_text(f"{key}: {text}\n")
    with pytest.raises(ConfigError) as yaml_info:
        load_yaml(yaml)
    assert str(yaml_info.value).startswith(f"{yaml}: {message}")
    flag = FIELDS[key].metadata["flag"]
    if key == "episodes":
        # typer itself refuses 2.5 for an int flag; the value reaches the validator as a Python float
        with pytest.raises(ConfigError) as cl_info:
            resolve(None, None, {key: float(text)})
    else:
        good = tmp_path / "ok.eth"
        good.write_text(CORRIDOR)
        r = cli(good, flag, text, "--out", tmp_path / "run")
        assert r.exit_code == 2 and f"command line: {message}" in r.stderr, r.output
        assert not (tmp_path / "run").exists()  # refused before anything was written
        with pytest.raises(ConfigError) as cl_info:
            resolve(None, None, {key: int(text)})
    assert str(cl_info.value).startswith(f"command line: {message}")


def test_a_run_option_is_refused_in_a_spec_but_taken_from_yaml(tmp_path: Path) -> None:
    with pytest.raises(SpecError) as info:
        parse_spec(CORRIDOR.replace("  steps 100\n", "  threads 2\n"), "bad.eth")
    assert "cannot be set in a spec" in info.value.message and "--config" in info.value.hint
    (tmp_path / "c.yaml").write_text("threads: 2\n")
    assert resolve(None, load_yaml(tmp_path / "c.yaml")).threads == 2
    with pytest.raises(ConfigError, match="unknown training option 'epsilon_decay_fraction'"):
        resolve(None, {"epsilon_decay_fraction": 0.5})


def test_every_option_has_one_line_of_doc_and_a_valid_default() -> None:
    for name, f in FIELDS.items():
        assert f.metadata["doc"] and "\n" not in f.metadata["doc"], name
        assert check_option(name, f.default) == f.default, name
    assert set(defaults()) == set(SPEC_OPTIONS) and set(defaults(None)) == set(FIELDS)
    assert "epsilon_decay_fraction" not in FIELDS


def test_random_start_has_one_default() -> None:
    assert DEFAULTS.random_start is True
    parsed = corridor()
    assert parsed.training["random_start"] is DEFAULTS.random_start
    # A spec whose training dict does not name the option (a spec built in code): the table's default.
    bare = dataclasses.replace(parsed, training={})
    assert resolve_options(bare, None, None, None) == (DEFAULTS.random_start, DEFAULTS.end_on_violation,
                                                       DEFAULTS.steps)
    assert BatchedProductEnv(bare, num_envs=2, seed=0).random_start is DEFAULTS.random_start
    assert ProductEnv(bare).random_start is DEFAULTS.random_start
    assert resolve(bare.training).random_start is DEFAULTS.random_start


def test_compile_spec_builds_once_per_spec_object(monkeypatch) -> None:
    calls = []
    real = compile_module.translate_spec

    def counting(spec):
        calls.append(spec)
        return real(spec)

    monkeypatch.setattr(compile_module, "translate_spec", counting)
    spec = corridor()
    first = compile_spec(spec)
    assert compile_spec(spec) is first and len(calls) == 1
    assert first.product.ldgba is first.ldgba
    other = corridor()  # equal text, another object: compiled on its own
    assert compile_spec(other) is not first and len(calls) == 2
    assert first.analysis is first.analysis and first.analysis.feasible
    assert first.analysis_at(0.9) is first.analysis_at(0.9) and first.analysis_at(0.9) is not first.analysis
    assert first.analysis_at(None) is first.analysis_at(float(spec.training["gamma"]))


def _bare_run(tmp_path: Path) -> Path:
    spec = corridor()
    create_run(tmp_path / "run", compile_spec(spec), resolve(spec.training, None, {"device": "cpu"}))
    return tmp_path / "run"


def test_resume_with_an_edited_spec_lists_the_differing_sections(tmp_path: Path) -> None:
    run = _bare_run(tmp_path)
    edited = tmp_path / "edited.eth"
    edited.write_text(CORRIDOR.replace("a . . . b", "a # . . b").replace("task G F (a & F b)",
                                                                         "task G F (b & F a)"))
    r = cli(edited, "--resume", run)
    assert r.exit_code == 2
    assert f"{run}: the run was trained on another spec than {edited}" in r.stderr
    assert "its spec.eth differs in: grid, task" in r.stderr, r.stderr
    # The same rule as the readers'.
    with pytest.raises(RunFolderError, match="differs in: grid, task"):
        open_run(run, parse_spec(edited.read_text(), str(edited)))
    # Another name, comments and training section: the same model, so the resume goes on (to the checkpoint).
    same = tmp_path / "same.eth"
    same.write_text("# a comment\n" + CORRIDOR.replace('"corridor"', '"renamed"').replace("steps 100", "steps 7"))
    resumed = resume_run(run, parse_spec(same.read_text(), str(same)))
    assert resumed.options.steps == 100  # the run's config.yaml, not the given spec's training section
    resumed.folder.close()  # resume_run holds the folder's lock until then
    # The run has no checkpoint yet (as if killed before its first): the resume starts it from the beginning.
    r = cli(same, "--resume", run, "--max-env-steps", 8, "--envs", 4)
    assert r.exit_code == 0 and "no checkpoint yet" in r.stderr, r.output


def test_open_run_without_a_spec_uses_the_runs_own(tmp_path: Path) -> None:
    run = _bare_run(tmp_path)
    handle = open_run(run)
    assert handle.spec.name == "corridor" and handle.trained_spec is handle.spec
    assert (handle.obs_history, handle.label_history, handle.gamma) == (5, 3, 0.95)
    with pytest.raises(RunFolderError, match="policy.pt: no such file"):
        handle.net  # noqa: B018 -- no policy was trained; loading it is the error


def test_train_help_lists_the_flags_from_the_options_table() -> None:
    r = CliRunner().invoke(app, ["train", "--help"], env={"COLUMNS": "200"})
    assert r.exit_code == 0
    for flag in ("--out", "--config", "--resume", "--plain", "--seed", "--episodes", "--steps", "--envs",
                 "--max-env-steps", "--time-limit", "--automaton-aware", "--task-unaware", "--device",
                 "--no-early-stop", "--shield"):
        assert flag in r.output, flag
    for name, f in FIELDS.items():
        flag = f.metadata["flag"]
        if flag is not None:
            help_text = f.metadata["flag_help"] or f.metadata["doc"]
            assert help_text[1:40] in r.output, name
    assert "Parallel environment copies collected together" in r.output
    assert "Train for the whole budget" in r.output


def test_flags_reach_the_options(tmp_path: Path, monkeypatch) -> None:
    seen = {}

    def fake_train(spec_path, out, config_path, resume, plain, overrides, automaton=None):
        seen.update(overrides)

    monkeypatch.setattr("ethiplan.commands.train._train", fake_train)
    spec = tmp_path / "s.eth"
    spec.write_text(CORRIDOR)
    assert cli(spec, "--envs", 3, "--no-early-stop", "--task-unaware", "--shield", "--teacher").exit_code == 0
    assert seen["num_envs"] == 3 and seen["early_stop"] is False and seen["automaton_aware"] is False
    assert seen["shield"] is True and seen["seed"] is None and seen["device"] is None
    # --teacher is the margin teacher the suite was measured with; the shaping is --set teacher=true
    assert seen["teacher_margin"] == TEACHER_MARGIN > 0 and "teacher" not in seen
    seen.clear()
    assert cli(spec).exit_code == 0
    assert seen["early_stop"] is None and seen["shield"] is None  # a switch not given leaves the option alone
    assert seen["teacher_margin"] is None
    cfg = resolve(corridor().training, None, {"num_envs": 3, "early_stop": False})
    assert (cfg.num_envs, cfg.early_stop) == (3, False)


def test_algorithm1_undoes_every_departure_of_the_training_table():
    """The peers benchmark's "Algorithm 1 as written" sets what the last column of ``docs/training.md``'s
    departures table gives for each learner option (the harness sets the budget, the judge and the starts)."""
    import re

    import yaml

    from ethiplan.bench.peers import ALGORITHM1, HARNESS_OPTIONS

    text = (Path(__file__).resolve().parents[1] / "docs" / "training.md").read_text()
    rows = text.split("| departure | why | option (default) | Algorithm 1 / the paper |", 1)[1].split("\n\n", 1)[0]
    undo = {}
    for line in rows.splitlines()[2:]:
        paper = line.strip().strip("|").split("|")[-1]
        for key, value in re.findall(r"`(\w+): ([^`]+)`", paper):
            if key in SPEC_OPTIONS and key not in HARNESS_OPTIONS and not key.startswith("eval_"):
                undo[key] = yaml.safe_load(value)
    assert len(undo) >= 10, "the departures table was not found or not read"
    assert {k: undo[k] for k in sorted(undo)} == {k: ALGORITHM1[k] for k in sorted(ALGORITHM1)}
