"""Run folders under a hostile user: concurrent writers, SIGKILLs, damaged files, crafted pickles and YAML tags.

Every damaged input must give a clear error and the exit code of the README's
table (0 ok, 1 the result fails its check, 2 bad usage or bad input), never a
traceback. The 10-kill and 2-kill tests are ``slow`` (``make test-all``: each
kill costs a process start, torch's import included); one kill during a
checkpoint write runs in the fast suite.
"""

from __future__ import annotations

import csv
import os
import pickle
import random
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agent_fixtures import CORRIDOR, GUARDED
from conftest import ROOT
from ethiplan.agent.checkpoint import CHECKPOINT, EVAL, MANIFEST, METRICS, POLICY, RunFolder
from ethiplan.cli import app
from ethiplan.errors import RunFolderLockedError

# A short run: checkpoints and evaluations every 200 steps, a small replay memory (small checkpoints).
CONFIG = ("num_envs: 4\nlearning_starts: 100\neval_every: 200\neval_episodes: 2\ncheckpoint_every: 200\n"
          "log_every: 50\nearly_stop: false\ndevice: cpu\nupdates_per_step: 0.25\nreplay_size: 2000\n"
          "obs_hidden: 16\nlabel_hidden: 8\nfc_hidden: 16\n")
BUDGET = 600


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def no_traceback(result) -> None:
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(spec, config, run folder): a finished short run of the corridor."""
    base = tmp_path_factory.mktemp("reliability")
    spec, conf, run = base / "corridor.eth", base / "c.yaml", base / "run"
    spec.write_text(CORRIDOR)
    conf.write_text(CONFIG)
    r = invoke("train", spec, "--out", run, "--config", conf, "--max-env-steps", BUDGET, "--plain")
    assert r.exit_code == 0, r.output
    return spec, conf, run


def copy_run(run: Path, to: Path) -> Path:
    shutil.copytree(run, to)
    return to


# -- the lock: one writer at a time ------------------------------------------


def test_a_second_writer_is_refused_with_the_holders_pid(trained, tmp_path) -> None:
    spec, conf, run = trained
    run = copy_run(run, tmp_path / "run")
    holder = RunFolder(run)
    holder.reopen()
    try:
        before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
        r = invoke("train", "--resume", run, "--plain")
        assert r.exit_code == 2 and f"process {os.getpid()} is writing this run folder" in r.stderr, r.output
        no_traceback(r)
        r = invoke("train", spec, "--out", run, "--plain")
        assert r.exit_code == 2 and "already holds a training run" in r.stderr
        with pytest.raises(RunFolderLockedError) as info:
            RunFolder(run).reopen()
        assert info.value.pid == os.getpid()
        # Readers never need the lock.
        r = invoke("eval", spec, "--run", run, "--episodes", 1, "--steps", 20)
        assert r.exit_code in (0, 1), r.output
        after = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and p.name != ".lock"}
        assert after == {k: v for k, v in before.items() if k != ".lock"}
    finally:
        holder.close()
    r = invoke("train", "--resume", run, "--plain")  # released: the resume goes on
    assert r.exit_code == 0, r.output


def test_two_fresh_trainings_into_one_folder_cannot_both_write(tmp_path) -> None:
    spec = tmp_path / "corridor.eth"
    spec.write_text(CORRIDOR)
    run = tmp_path / "run"
    first = RunFolder(run)
    first.create(CORRIDOR, "{}\n")  # the first writer, still running
    try:
        r = invoke("train", spec, "--out", run, "--plain")
        assert r.exit_code == 2 and "already holds a training run" in r.stderr
    finally:
        first.close()
    # The race: the second arrives after the first took the lock, before it wrote a file.
    shutil.rmtree(run)
    run.mkdir()
    first = RunFolder(run)
    first.lock()
    try:
        with pytest.raises(RunFolderLockedError, match=f"process {os.getpid()} is writing this run folder"):
            RunFolder(run).create(CORRIDOR, "{}\n")
        assert [p.name for p in run.iterdir()] == [".lock"]
    finally:
        first.close()


# -- the manifest: is it a run folder, is it ours, does the spec still match --


def test_training_into_a_folder_that_holds_anything_else_is_refused(tmp_path) -> None:
    spec = tmp_path / "corridor.eth"
    spec.write_text(CORRIDOR)
    # A run killed before its first checkpoint, of an older ethiplan (no run.json, no checkpoint.pt) ...
    old = tmp_path / "old"
    old.mkdir()
    for name, text in (("spec.eth", CORRIDOR), ("metrics.csv", "episode\n1\n"), ("policy.pt", "x")):
        (old / name).write_text(text)
    # ... and a user's folder.
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("my notes")
    for folder in (old, mine):
        before = sorted(p.name for p in folder.iterdir())
        r = invoke("train", spec, "--out", folder, "--plain")
        assert r.exit_code == 2 and "not empty, and not an ethiplan run folder" in r.stderr, r.output
        assert sorted(p.name for p in folder.iterdir()) == before  # not even a lock file
    assert (mine / "notes.txt").read_text() == "my notes"


def test_the_manifest_is_written_first_and_names_the_version_hashes_and_files(trained) -> None:
    import json

    from ethiplan import __version__
    from ethiplan.agent.checkpoint import FILES, sha256_text

    _, _, run = trained
    manifest = json.loads((run / MANIFEST).read_text())
    assert manifest["format"] == "ethiplan-run/1" and manifest["ethiplan_version"] == __version__
    assert manifest["spec_sha256"] == sha256_text((run / "spec.eth").read_text())
    assert manifest["config_sha256"] == sha256_text((run / "config.yaml").read_text())
    assert manifest["files"] == list(FILES)
    assert manifest["checkpoint"]["env_steps"] == BUDGET
    # every file of the folder is one of the set
    assert {p.name for p in run.iterdir()} <= set(FILES)


def test_resume_after_spec_eth_was_edited_names_it_and_the_sections(trained, tmp_path) -> None:
    spec, _, run = trained
    run = copy_run(run, tmp_path / "run")
    # Same map, another task and step cost: before, the old weights trained on the new task silently.
    edited = CORRIDOR.replace("task G F (a & F b)", "task G F b").replace("step -0.01", "step -0.05")
    (run / "spec.eth").write_text(edited)
    r = invoke("train", "--resume", run, "--plain")
    assert r.exit_code == 2, r.output
    assert f"{run / 'spec.eth'}: edited after the run started" in r.stderr
    assert "differs from the spec the run was trained on (recorded in run.json) in: task, rewards" in r.stderr
    no_traceback(r)
    # the readers use the same rule, through the same function
    r = invoke("eval", spec, "--run", run, "--episodes", 1)
    assert r.exit_code == 2 and "in: task, rewards" in r.stderr
    # A comment, the name or the training section change no model: accepted.
    (run / "spec.eth").write_text("# my note\n" + CORRIDOR.replace("steps 100", "steps 90"))
    r = invoke("train", "--resume", run, "--plain")
    assert r.exit_code == 0, r.output


def test_resume_with_another_map_says_spec_eth_changed_not_checkpoint_mismatch(trained, tmp_path) -> None:
    _, _, run = trained
    run = copy_run(run, tmp_path / "run")
    (run / "spec.eth").write_text(CORRIDOR.replace("a . . . b", "a . . . . b"))
    r = invoke("train", "--resume", run, "--plain")
    assert r.exit_code == 2 and "spec.eth: edited after the run started" in r.stderr and "in: grid" in r.stderr
    assert "checkpoint.pt: does not match" not in r.stderr


def test_resume_of_a_run_killed_before_its_first_checkpoint_starts_again(trained, tmp_path) -> None:
    _, _, run = trained
    run = copy_run(run, tmp_path / "run")
    import json

    manifest = json.loads((run / MANIFEST).read_text())
    manifest["checkpoint"] = None
    (run / MANIFEST).write_text(json.dumps(manifest))
    (run / CHECKPOINT).unlink()
    r = invoke("train", "--resume", run, "--plain", "--max-env-steps", 200)
    assert r.exit_code == 0 and "no checkpoint yet" in r.stderr, r.output
    episodes = [int(row["episode"]) for row in csv.DictReader(open(run / METRICS))]
    assert episodes == list(range(1, len(episodes) + 1))
    assert RunFolder(run).load_checkpoint()["counters"]["env_steps"] == 200


# -- the model a run trained on, whatever today's defaults ---------------------


@pytest.fixture(scope="module")
def obliged(tmp_path_factory) -> Path:
    """A short run of the shipped conditional obligation: its hard norm has acceptance sets, so the
    reward's frontier setting, which the spec leaves to its default, shapes the product."""
    base = tmp_path_factory.mktemp("obliged")
    conf, run = base / "c.yaml", base / "run"
    conf.write_text(CONFIG)
    r = invoke("train", ROOT / "specs" / "conditional.eth", "--out", run, "--config", conf, "--max-env-steps", 200,
               "--plain")
    assert r.exit_code == 0, r.output
    return run


def _edit_manifest(run: Path, edit) -> None:
    import json

    manifest = json.loads((run / MANIFEST).read_text())
    edit(manifest)
    (run / MANIFEST).write_text(json.dumps(manifest))


def test_the_manifest_records_the_model_with_its_defaults_written_out(obliged) -> None:
    import json

    from ethiplan.spec import parse_spec
    from ethiplan.spec.compare import spec_differences

    manifest = json.loads((obliged / MANIFEST).read_text())
    assert "frontier" not in (obliged / "spec.eth").read_text()  # the spec leaves it to the default
    assert "  frontier task\n" in manifest["spec_model"]
    assert spec_differences(parse_spec(manifest["spec_model"]), parse_spec((obliged / "spec.eth").read_text())) == []


def test_a_resume_trains_on_the_recorded_model_after_a_default_changed(obliged, tmp_path) -> None:
    from ethiplan.runs import resume_run

    run = copy_run(obliged, tmp_path / "run")
    # As if the run had started under a default of `frontier all`: its record says so, today's parse says task.
    _edit_manifest(run, lambda m: m.update(spec_model=m["spec_model"].replace("frontier task", "frontier all")))
    resumed = resume_run(run)
    try:
        assert resumed.compiled.spec.rewards.frontier == "all"
        assert "differs from its spec as read with today's defaults in: rewards" in resumed.note
    finally:
        resumed.folder.close()
    # The command says so (from scratch here: this checkpoint belongs to the other model).
    _edit_manifest(run, lambda m: m.update(checkpoint=None))
    (run / CHECKPOINT).unlink()
    r = invoke("train", "--resume", run, "--plain", "--max-env-steps", 200)
    assert r.exit_code == 0, r.output
    assert "note:" in r.stderr and "continues on the recorded one" in r.stderr


@pytest.mark.parametrize("created, explicit, frontier", [
    ("2026-12-18T10:00:00Z", False, "all"),   # before `frontier task` was the default
    ("2026-12-18T13:00:00Z", False, "task"),  # after
    ("2026-12-18T10:00:00Z", True, "task"),   # before, but the spec sets it
])
def test_a_folder_without_the_record_resumes_with_the_defaults_of_its_creation_time(
        obliged, tmp_path, created, explicit, frontier) -> None:
    from ethiplan.runs import resume_run

    run = copy_run(obliged, tmp_path / "run")
    _edit_manifest(run, lambda m: (m.pop("spec_model"), m.update(created=created)))
    if explicit:  # the same model in today's reading: accepted as an edit that changes nothing
        text = (run / "spec.eth").read_text().replace("  step -0.01\n", "  step -0.01\n  frontier task\n")
        assert "frontier task" in text
        (run / "spec.eth").write_text(text)
    resumed = resume_run(run)
    try:
        assert resumed.compiled.spec.rewards.frontier == frontier
        assert (resumed.note is not None) == (frontier == "all")
        if resumed.note:
            assert "frontier all (today: task)" in resumed.note
    finally:
        resumed.folder.close()


def test_a_folder_without_a_manifest_predates_the_changed_default_and_keeps_it_when_adopted(obliged, tmp_path) -> None:
    import json

    from ethiplan.runs import resume_run

    run = copy_run(obliged, tmp_path / "run")
    (run / MANIFEST).unlink()  # a folder of an ethiplan before run.json: before `frontier task` too
    for attempt in range(2):  # the first resume writes a manifest; the second reads the model it recorded
        resumed = resume_run(run)
        try:
            assert resumed.compiled.spec.rewards.frontier == "all"
            assert resumed.note is not None
        finally:
            resumed.folder.close()
    assert "frontier all" in json.loads((run / MANIFEST).read_text())["spec_model"]


# -- temp files of atomic writes ----------------------------------------------


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_temp_files_of_a_killed_writer_are_removed_on_the_next_open(trained, tmp_path) -> None:
    spec, _, run = trained
    run = copy_run(run, tmp_path / "run")
    dead = _dead_pid()
    stale = [run / f".checkpoint.pt.tmp-{dead}", run / f".policy.pt.tmp-{dead}"]
    live = run / f".checkpoint.pt.tmp-{os.getppid()}"  # a writer that still runs: left alone
    for p in (*stale, live):
        p.write_bytes(b"\0" * 1000)
    r = invoke("eval", spec, "--run", run, "--episodes", 1, "--steps", 20)
    assert r.exit_code in (0, 1), r.output
    assert not any(p.exists() for p in stale) and live.exists()
    stale[0].write_bytes(b"\0")
    r = invoke("train", "--resume", run, "--plain")
    assert r.exit_code == 0 and not stale[0].exists(), r.output
    live.unlink()


def test_an_interrupted_atomic_write_leaves_no_temp_file(tmp_path, monkeypatch) -> None:
    from ethiplan.agent import checkpoint

    def interrupted(fd):
        raise KeyboardInterrupt

    monkeypatch.setattr(checkpoint.os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        checkpoint.atomic_write_bytes(tmp_path / "checkpoint.pt", b"data")
    assert list(tmp_path.iterdir()) == []


# -- the findings: each was a traceback or a wrong answer -------------------------


def test_empty_policy_and_checkpoint_are_clear_errors(trained, tmp_path) -> None:
    spec, _, run = trained
    run = copy_run(run, tmp_path / "run")
    (run / POLICY).write_bytes(b"")
    for args in (("eval", spec, "--run", run), ("render", spec, "--run", run, "--plain")):
        r = invoke(*args)
        assert r.exit_code == 2 and "policy.pt: empty (0 bytes)" in r.stderr, r.output
        no_traceback(r)
    (run / CHECKPOINT).write_bytes(b"")
    r = invoke("train", "--resume", run)
    assert r.exit_code == 2 and "checkpoint.pt: empty (0 bytes)" in r.stderr, r.output
    no_traceback(r)


BAD_UTF8 = b"\xff\xfe\x00bad"


def _inject(path: Path) -> None:
    data = path.read_bytes()
    line_two = data.index(b"\n") + 1
    path.write_bytes(data[:line_two] + BAD_UTF8 + data[line_two:])


@pytest.mark.parametrize("name,command", [
    ("metrics.csv", "plot"), ("metrics.csv", "resume"), ("eval.csv", "resume"),
    ("config.yaml", "eval"), ("config.yaml", "resume"), ("spec.eth", "eval"), ("spec.eth", "resume")])
def test_non_utf8_bytes_in_a_run_file_name_the_file_and_line(trained, tmp_path, name, command) -> None:
    spec, _, run = trained
    run = copy_run(run, tmp_path / "run")
    (run / MANIFEST).unlink()  # an older run folder: the bytes reach the parsers, not only the hash check
    _inject(run / name)
    args = {"plot": ("plot", run, "--out", tmp_path / "c.png"), "resume": ("train", "--resume", run),
            "eval": ("eval", spec, "--run", run)}[command]
    r = invoke(*args)
    assert r.exit_code == 2, r.output
    assert f"{run / name}:2:1: not UTF-8 text (byte 0xff)" in r.stderr, r.stderr
    no_traceback(r)


def test_non_utf8_config_file_and_ltl_file_and_stdin(tmp_path) -> None:
    spec = tmp_path / "corridor.eth"
    spec.write_text(CORRIDOR)
    conf = tmp_path / "c.yaml"
    conf.write_bytes(b"seed: 1\n" + BAD_UTF8 + b"\n")
    r = invoke("train", spec, "--config", conf, "--out", tmp_path / "run")
    assert r.exit_code == 2 and f"{conf}:2:1: not UTF-8 text" in r.stderr, r.output
    no_traceback(r)
    formulas = tmp_path / "f.ltl"
    formulas.write_bytes(b"G F a\n" + BAD_UTF8 + b"\n")
    r = invoke("ltl", "-F", formulas)
    assert r.exit_code == 2 and f"{formulas}:2:1: not UTF-8 text" in r.stderr, r.output
    no_traceback(r)
    r = CliRunner().invoke(app, ["ltl", "-F", "-"], input=b"G F a\n" + BAD_UTF8)
    assert r.exit_code == 2 and "<stdin>:2:1: not UTF-8 text" in r.stderr, r.output
    bad_spec = tmp_path / "bad.eth"
    bad_spec.write_bytes(CORRIDOR.encode().replace(b"corridor", b"corr\xffidor"))
    r = invoke("check", bad_spec)
    assert r.exit_code == 1 and f"{bad_spec}:1:11: error: cannot read the spec: not UTF-8 text" in r.stderr


@pytest.mark.parametrize("command", ["eval", "render"])
def test_a_negative_seed_is_a_usage_error(trained, command) -> None:
    spec, _, run = trained
    r = invoke(command, spec, "--run", run, "--seed", -5)
    assert r.exit_code == 2 and "must be at least 0, got -5" in r.output
    no_traceback(r)


def test_eval_validates_config_yaml_with_the_one_validator(trained, tmp_path) -> None:
    spec, _, run = trained
    for i, (edit, message) in enumerate([
            (lambda t: t.replace("batch: 64", "batch: -3"), "training option 'batch' must be at least 1, got -3"),
            (lambda t: t + "batchsize: 3\n", "unknown training option 'batchsize'")]):
        folder = copy_run(run, tmp_path / f"run{i}")
        (folder / MANIFEST).unlink()  # an older run folder: no hash to catch the edit first
        (folder / "config.yaml").write_text(edit((folder / "config.yaml").read_text()))
        r = invoke("eval", spec, "--run", folder, "--episodes", 1)
        assert r.exit_code == 2 and f"{folder / 'config.yaml'}: {message}" in r.stderr, r.output
    # with a manifest, any edit of config.yaml is caught by its hash
    folder = copy_run(run, tmp_path / "run9")
    (folder / "config.yaml").write_text((folder / "config.yaml").read_text().replace("batch: 64", "batch: 16"))
    r = invoke("eval", spec, "--run", folder, "--episodes", 1)
    assert r.exit_code == 2 and "config.yaml: changed after the run started" in r.stderr


def test_the_translator_refusal_is_located_in_the_spec(tmp_path) -> None:
    names = "abcdefghijklmno"  # 15 propositions: more than the translator's 10
    text = (f'name "many"\nmap {{\n  {" ".join(names)}\n}}\nstart (0, 0)\nlabels {{\n'
            + "".join(f"  {n}: {n}\n" for n in names)
            + "}\nactions 4\nmotion deterministic\nobservation 1.0\ntask "
            + " & ".join(f"G F {n}" for n in names) + "\nrewards {\n  accept 1.0\n  step -0.01\n}\n")
    line = text.splitlines().index(next(t for t in text.splitlines() if t.startswith("task "))) + 1
    spec = tmp_path / "many.eth"
    spec.write_text(text)
    for command in ("check", "train"):
        r = invoke(command, spec, "--out", tmp_path / "run") if command == "train" else invoke(command, spec)
        assert r.exit_code == (1 if command == "check" else 2), r.output
        assert f"{spec}:{line}:6: error: the task cannot be translated to an automaton: 15 atomic propositions" \
            in r.stderr, r.stderr
        no_traceback(r)


def test_train_bad_arguments_exit_2_like_eval(tmp_path) -> None:
    spec = tmp_path / "corridor.eth"
    spec.write_text(CORRIDOR)
    for args in (("--envs", 0), ("--seed", -1), ("--device", "tpu")):
        r = invoke("train", spec, "--out", tmp_path / "run", *args)
        assert r.exit_code == 2, (args, r.output)
        no_traceback(r)
    assert not (tmp_path / "run").exists()


def test_resume_of_a_missing_folder_says_no_such_run_folder(tmp_path) -> None:
    r = invoke("train", "--resume", tmp_path / "nowhere")
    assert r.exit_code == 2 and f"{tmp_path / 'nowhere'}: no such run folder" in r.stderr
    assert not (tmp_path / "nowhere").exists()


def test_a_second_ctrl_c_says_what_the_folder_keeps(tmp_path, monkeypatch) -> None:
    import ethiplan.pipeline

    def interrupted_twice(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(ethiplan.pipeline, "train_spec", interrupted_twice)
    spec = tmp_path / "corridor.eth"
    spec.write_text(CORRIDOR)
    r = invoke("train", spec, "--out", tmp_path / "run", "--envs", 4, "--plain")
    assert r.exit_code == 130
    assert f"interrupted twice: stopped at once, without a final checkpoint; {tmp_path / 'run'} keeps" in r.stderr
    assert f"--resume {tmp_path / 'run'}" in r.stderr
    assert RunFolder(tmp_path / "run").lock() is None  # the lock was released


def test_time_limit_on_resume_counts_the_resumed_session_only() -> None:
    from agent_fixtures import corridor
    from ethiplan.agent.train import Trainer
    from ethiplan.pipeline import train_spec
    from ethiplan.spec.options import resolve

    spec = corridor()
    cfg = resolve(spec.training, None, {"num_envs": 4, "learning_starts": 100, "eval_every": 0, "device": "cpu",
                                        "max_env_steps": 200, "time_limit": 60})
    trainer = Trainer(spec, cfg)
    trainer.seconds = 3600.0  # an earlier session trained for an hour
    result = train_spec(spec, cfg, trainer=trainer).result
    assert result.status == "budget" and result.env_steps == 200  # before: 'time-limit' at once, 0 steps


# -- crafted files: refused, with no side effect --------------------------------


class _Evil:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("name", [POLICY, CHECKPOINT])
@pytest.mark.parametrize("form", ["torch", "pickle"])
def test_crafted_pickles_are_refused_and_never_run(trained, tmp_path, name, form) -> None:
    import torch

    spec, _, run = trained
    run = copy_run(run, tmp_path / "run")
    marker = tmp_path / "marker"
    payload = {"net": _Evil(marker), "target": {}, "optimizer": {}, "counters": {}, "shape": {}}
    if form == "torch":
        torch.save(payload, run / name)
    else:
        (run / name).write_bytes(pickle.dumps(payload, protocol=2))  # the protocol torch writes
    args = ("eval", spec, "--run", run) if name == POLICY else ("train", "--resume", run)
    r = invoke(*args)
    assert r.exit_code == 2 and f"{name}: refused: the file holds objects other than tensors" in r.stderr, r.output
    assert "weights_only" not in r.output  # never the advice to load it unsafely
    no_traceback(r)
    assert not marker.exists()


def test_yaml_tags_are_refused_and_never_run(trained, tmp_path) -> None:
    spec, _, run = trained
    marker = tmp_path / "marker"
    tag = f"seed: !!python/object/apply:os.system ['touch {marker}']\n"
    conf = tmp_path / "c.yaml"
    conf.write_text(tag)
    r = invoke("train", spec, "--config", conf, "--out", tmp_path / "new")
    assert r.exit_code == 2 and f"{conf}:1:7: refused" in r.stderr, r.output
    folder = copy_run(run, tmp_path / "run")
    (folder / MANIFEST).unlink()  # so the tag reaches the YAML reader
    (folder / "config.yaml").write_text(tag)
    for args in (("eval", spec, "--run", folder), ("train", "--resume", folder)):
        r = invoke(*args)
        assert r.exit_code == 2 and "config.yaml:1:7: refused" in r.stderr, r.output
        no_traceback(r)
    assert not marker.exists()


# -- every file damaged in every way, through every reader -----------------------

FILES_READ = {
    "eval": {MANIFEST, "spec.eth", "config.yaml", POLICY},
    "render": {MANIFEST, "spec.eth", "config.yaml", POLICY},
    "plot": {METRICS},
    "resume": {MANIFEST, "spec.eth", "config.yaml", CHECKPOINT, METRICS, EVAL},
}
DAMAGED = [MANIFEST, "spec.eth", "config.yaml", METRICS, EVAL, CHECKPOINT, POLICY, ".lock"]
DAMAGES = ["empty", "half", "random", "utf8", "wrong"]


def _damage(run: Path, name: str, how: str) -> None:
    import torch

    path = run / name
    data = path.read_bytes()
    if how == "empty":
        path.write_bytes(b"")
    elif how == "half":
        path.write_bytes(data[: len(data) // 2])
    elif how == "random":
        path.write_bytes(random.Random(name).randbytes(max(64, len(data))))
    elif how == "utf8":
        middle = len(data) // 2
        path.write_bytes(data[:middle] + b"\xc3\x28\xff" + data[middle + 3:])
    elif name == MANIFEST:
        path.write_text('{"format": "someone-else/9", "files": []}\n')
    elif name == "spec.eth":
        path.write_text(GUARDED)
    elif name == "config.yaml":
        path.write_text(data.decode().replace("gamma: 0.95", "gamma: 0.5"))
    elif name in (METRICS, EVAL):
        path.write_text("when,what\n1,2\n")
    elif name == CHECKPOINT:
        shutil.copyfile(run / POLICY, path)  # a real torch file, but a policy, not a checkpoint
    elif name == POLICY:
        torch.save({"net": {"w": torch.zeros(2)}, "shape": {"num_cells": 5}}, path)
    else:
        path.write_text("not a pid\n")


def _command(command: str, spec: Path, run: Path, tmp: Path) -> tuple:
    return {"eval": ("eval", spec, "--run", run, "--episodes", 1, "--steps", 20),
            "render": ("render", spec, "--run", run, "--plain", "--steps", 20),
            "plot": ("plot", run, "--out", tmp / "curve.png"),
            "resume": ("train", "--resume", run, "--plain")}[command]


def _check_damaged(trained, tmp_path, name: str, how: str, command: str) -> None:
    spec, _, run = trained
    run = copy_run(run, tmp_path / "run")
    _damage(run, name, how)
    r = invoke(*_command(command, spec, run, tmp_path))
    no_traceback(r)
    needed = name in FILES_READ[command]
    if needed and command == "plot" and how == "half":
        # A cut log keeps its complete rows: plot draws them (the cut row is an append in progress),
        # or says the log holds no episode yet.
        assert r.exit_code == 0 or (r.exit_code == 2 and "no episodes yet" in r.stderr), r.output
    elif needed:
        assert r.exit_code == 2, (name, how, command, r.output)
        assert name in r.stderr, (name, how, command, r.stderr)
        assert len(r.stderr.strip().splitlines()) <= 12  # one clear message, not a dump
    else:
        assert r.exit_code in (0, 1), (name, how, command, r.output)


# The fast suite: every file and damage through eval and --resume (the two readers of the most files),
# and every file through render and plot with one damage each; `make test-all` runs every combination.
FAST = [(n, h, c) for n in DAMAGED for h in DAMAGES for c in ("eval", "resume")]
FAST += [(n, h, c) for n, h in zip(DAMAGED, DAMAGES * 2) for c in ("render", "plot")]
ALL = [(n, h, c) for n in DAMAGED for h in DAMAGES for c in FILES_READ if (n, h, c) not in FAST]


@pytest.mark.parametrize("name,how,command", FAST)
def test_damaged_run_file(trained, tmp_path, name, how, command) -> None:
    _check_damaged(trained, tmp_path, name, how, command)


@pytest.mark.slow
@pytest.mark.parametrize("name,how,command", ALL)
def test_damaged_run_file_every_combination(trained, tmp_path, name, how, command) -> None:
    _check_damaged(trained, tmp_path, name, how, command)


# -- one exit-code table for every command ----------------------------------------


def test_exit_codes_of_every_command(trained, tmp_path) -> None:
    spec, _, run = trained
    bad = tmp_path / "bad.eth"
    bad.write_text("map {\n  . g .\n  . .\n}\n")
    missing = tmp_path / "missing"
    table = {
        "check": [((spec,), 0), ((bad,), 1), ((spec, "--bogus"), 2)],
        "ltl": [(("G F a",), 0), (("G F (a",), 1), ((), 2), (("-F", missing), 2)],
        "train": [((bad, "--out", tmp_path / "t1"), 2), (("--resume", missing), 2), ((spec, "--envs", 0), 2),
                  (("--resume", copy_run(run, tmp_path / "t2"), "--plain"), 0)],
        "eval": [((spec, "--run", run, "--episodes", 1, "--steps", 1), 1), ((spec, "--run", missing), 2),
                 ((bad, "--run", run), 2), ((spec, "--run", run, "--episodes", 0), 2)],
        "render": [((spec, "--plain"), 0), ((bad,), 2), ((spec, "--run", missing), 2), ((spec, "--steps", 0), 2)],
        "plot": [((run, "--out", tmp_path / "c.png"), 0), ((missing,), 2), ((run, "--out", tmp_path / "c.gif"), 2)],
    }
    registered = {c.name or c.callback.__name__ for c in app.registered_commands}
    assert set(table) <= registered
    for command, cases in table.items():
        for args, code in cases:
            r = invoke(command, *args)
            assert r.exit_code == code, (command, args, r.output)
            no_traceback(r)


def test_the_readme_documents_the_exit_code_table_for_every_command() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## Exit codes"):]
    section = section[: section.index("\n## ", 4)]
    for command in app.registered_commands:
        assert f"| `{command.name}` |" in section, command.name
    for code in ("0", "1", "2"):
        assert re.search(rf"\b{code}\b", section)


# -- SIGKILL at random points -----------------------------------------------------


class _Training:
    """``ethiplan train`` in a subprocess, its stdout read as it comes (the last logged step count)."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT), "COLUMNS": "200"}
        self.proc = subprocess.Popen([sys.executable, "-m", "ethiplan.cli", "train", *args, "--plain"], cwd=cwd,
                                     env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.started = threading.Event()
        self.logged = 0
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.startswith("training "):
                self.started.set()
            m = re.match(r"steps\s+([\d,]+)/", line)
            if m:
                self.logged = int(m.group(1).replace(",", ""))
        self.started.set()

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()
        self._reader.join(5)


def _kill_test(tmp_path: Path, kills: int, seed: int) -> dict:
    spec = tmp_path / "corridor.eth"
    spec.write_text(CORRIDOR)
    conf = tmp_path / "c.yaml"
    conf.write_text(CONFIG + "max_env_steps: 1000000\n")
    run = tmp_path / "run"
    rng = random.Random(seed)
    interval, envs = 200, 4
    lost, during_write = [], 0
    for k in range(kills):
        args = [str(spec), "--out", str(run), "--config", str(conf)] if k == 0 else ["--resume", str(run)]
        t = _Training(args, tmp_path)
        assert t.started.wait(180), t.proc.stderr.read()
        assert t.proc.poll() is None, "".join(t.lines) + t.proc.stderr.read()
        if k == min(1, kills - 1):  # while it runs, a second writer is refused, naming it
            r = invoke("train", "--resume", run, "--plain")
            assert r.exit_code == 2 and f"process {t.proc.pid} is writing this run folder" in r.stderr, r.output
        if k % 2 == 1 or kills == 1:  # kill while a checkpoint is being written
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and not any(
                    n.startswith(".checkpoint.pt.tmp-") for n in os.listdir(run)):
                time.sleep(0.0005)
            seen = any(n.startswith(".checkpoint.pt.tmp-") for n in os.listdir(run))
        else:
            time.sleep(rng.uniform(0.1, 2.0))
            seen = False
        t.kill()
        during_write += seen
        state = RunFolder(run).load_checkpoint() if (run / CHECKPOINT).exists() else None
        done = state["counters"]["env_steps"] if state else 0
        # A session killed before its first log line logged no progress: nothing of it is known lost.
        lost.append(max(0, t.logged - done))
        assert t.logged - done <= interval + envs, (k, t.logged, done)
    # The last resume runs to the end of a short budget.
    final = (RunFolder(run).load_checkpoint()["counters"]["env_steps"] if (run / CHECKPOINT).exists() else 0) + 400
    t = _Training(["--resume", str(run), "--max-env-steps", str(final)], tmp_path)
    assert t.proc.wait(300) == 0, "".join(t.lines) + t.proc.stderr.read()
    rows = list(csv.DictReader(open(run / METRICS)))
    episodes = [int(r["episode"]) for r in rows]
    assert episodes == list(range(1, len(episodes) + 1))  # unique, monotone, no gap
    steps = [int(r["env_steps"]) for r in rows]
    assert steps == sorted(steps) and steps[-1] <= final
    # An evaluation and its confirmation (the spec's longer episodes) share env_steps.
    evals = [(int(r["env_steps"]), int(r["steps"])) for r in csv.DictReader(open(run / EVAL))]
    assert evals == sorted(set(evals))
    assert RunFolder(run).load_checkpoint()["counters"]["env_steps"] == final
    assert not [n for n in os.listdir(run) if ".tmp" in n]  # the killed writers' temp files are gone
    r = invoke("eval", spec, "--run", run, "--episodes", 1, "--steps", 20)
    assert r.exit_code in (0, 1), r.output
    return {"kills": kills, "during_checkpoint_write": during_write, "lost_steps": lost,
            "max_lost": max(lost), "interval": interval}


def test_sigkill_during_a_checkpoint_write_is_resumable(tmp_path) -> None:
    # The fast suite's version (two processes: about 10 s of CPU, most of it importing torch twice).
    figures = _kill_test(tmp_path, kills=1, seed=1)
    assert figures["max_lost"] <= figures["interval"] + 4


@pytest.mark.slow
def test_sigkill_twice_during_training_is_always_resumable(tmp_path) -> None:
    figures = _kill_test(tmp_path, kills=2, seed=1)
    assert figures["max_lost"] <= figures["interval"] + 4


@pytest.mark.slow
def test_sigkill_ten_times_during_training_is_always_resumable(tmp_path) -> None:
    figures = _kill_test(tmp_path, kills=10, seed=2)
    print("kill test:", figures)  # the figures of docs/reliability.md (pytest -s)
    assert figures["max_lost"] <= figures["interval"] + 4
    assert figures["during_checkpoint_write"] >= 1
