"""The saved policy is the best evaluated one (violation-free, follows, satisfies, return), not the first."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from types import SimpleNamespace

import torch

from agent_fixtures import corridor
from ethiplan.agent.checkpoint import RunFolder, load_policy, policy_selection
from ethiplan.agent.train import Trainer
from ethiplan.eval.callback import AUDIT_CANDIDATES, AUDIT_OFFSET, REDRAW_OFFSET, EvalCallback, pooled_rates
from ethiplan.pipeline import train_spec
from ethiplan.runs import resume_run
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

    def scripted_evaluate(self, trainer, *, seed, weights=None, net=None, episodes=None, steps=None):
        assert episodes is None and steps is None  # no confirmation asked for
        rates = {**SCRIPT[len(weights_at)], "violations": 0, "mean_return": 0.0, "mean_cycle_length": 8.0}
        weights_at.append({k: v.detach().clone() for k, v in trainer.net.state_dict().items()})
        return SimpleNamespace(summary=SimpleNamespace(rates=lambda: rates)), None

    monkeypatch.setattr(EvalCallback, "evaluate", scripted_evaluate)
    spec = corridor()
    # eval_average 0: the script plays one evaluation of the latest weights per evaluation.
    cfg = resolve(spec.training, None, {"num_envs": 4, "learning_starts": 100, "eval_every": 200, "eval_average": 0,
                                        "max_env_steps": 1000, "device": "cpu", "seed": 0, "eval_confirm": 0,
                                        "eval_audit": 0})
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


# Each periodic evaluation follows the optimal cycle; its confirmation on full-length episodes
# (the second of each pair) fails twice, then holds.
SHORT = {"success_rate": 1.0, "satisfaction_rate": 1.0, "violation_free_rate": 1.0}
CONFIRMED_SCRIPT = [
    (SHORT, {"success_rate": 0.0, "satisfaction_rate": 0.5, "violation_free_rate": 1.0}),
    (SHORT, {"success_rate": 0.9, "satisfaction_rate": 1.0, "violation_free_rate": 0.95}),
    (SHORT, {"success_rate": 0.5, "satisfaction_rate": 0.95, "violation_free_rate": 1.0}),
]


def scripted_pairs(script, calls: list):
    """An ``EvalCallback.evaluate`` that plays ``script``'s (evaluation, confirmation) rates in turn."""
    flat = [rates for pair in script for rates in pair]

    def evaluate(self, trainer, *, seed, weights=None, net=None, episodes=None, steps=None):
        net = trainer.net if net is None else net
        judged = net.state_dict() if weights is None else weights  # the real one loads weights into net
        calls.append({"seed": seed, "episodes": episodes, "steps": steps, "env_steps": trainer.env_steps,
                      "weights": {k: v.detach().clone() for k, v in judged.items()}})
        rates = {**flat[len(calls) - 1], "violations": 0, "mean_return": 0.0, "mean_cycle_length": 8.0,
                 "mean_discounted_return": 0.1 * len(calls)}
        return SimpleNamespace(summary=SimpleNamespace(rates=lambda: rates)), None

    return evaluate


def scripted_run(tmp_path: Path, monkeypatch, script, calls: list, **options):
    """A corridor run into ``tmp_path / "run"`` whose evaluations play ``script`` (:func:`scripted_pairs`)."""
    monkeypatch.setattr(EvalCallback, "evaluate", scripted_pairs(script, calls))
    spec = corridor()
    # eval_average 0: the script plays one evaluation of the latest weights per evaluation.
    cfg = resolve(spec.training, None, {"num_envs": 4, "learning_starts": 100, "eval_every": 200, "eval_average": 0,
                                        "device": "cpu", "seed": 0, **options})
    folder = RunFolder(tmp_path / "run")
    folder.create(spec.source, "{}\n")
    try:
        return train_spec(spec, cfg, folder=folder)
    finally:
        folder.close()


def restored(folder: Path, run) -> Trainer:
    """A trainer restored from ``folder``'s checkpoint (with ``run``'s options: the folder's config.yaml is empty)."""
    resumed = resume_run(folder)
    trainer = Trainer(resumed.compiled.spec, run.trainer.cfg)
    try:
        resumed.restore(trainer)
    finally:
        resumed.folder.close()
    return trainer


def confirmed_run(tmp_path: Path, monkeypatch, script, calls: list, *, reconfirm: bool):
    """A corridor run whose evaluations and confirmations (7 episodes of 300 steps) play ``script``."""
    return scripted_run(tmp_path, monkeypatch, script, calls, max_env_steps=2000, eval_confirm=7,
                        eval_reconfirm=reconfirm, steps=300, eval_audit=0)


def test_a_run_stops_only_once_full_length_episodes_confirm_the_evaluation(tmp_path: Path, monkeypatch) -> None:
    calls: list[dict] = []
    run = confirmed_run(tmp_path, monkeypatch, CONFIRMED_SCRIPT, calls, reconfirm=False)

    # Every evaluation met the criterion, so every one was confirmed, on 7 episodes of the spec's 300 steps.
    assert len(calls) == 6 and [c["episodes"] for c in calls] == [None, 7] * 3
    assert [c["steps"] for c in calls] == [None, 300] * 3
    assert len({c["seed"] for c in calls}) == 6  # each evaluation draws its own noise
    # Solved at the third evaluation, the first whose confirmation satisfied the task with no violation.
    assert run.result.status == "solved" and run.result.solved_at_steps == calls[4]["env_steps"]
    with open(tmp_path / "run" / "eval.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["steps"] for r in rows][1::2] == ["300"] * 3 and [r["episodes"] for r in rows][1::2] == ["7"] * 3
    # The failed confirmations lowered their evaluations' keys: the first (satisfaction 0.5) was the
    # first best; the second (a violation) ranks below it; the third is saved.
    assert [r["best"] for r in rows] == ["1", "0", "0", "0", "1", "0"]
    net, _ = load_policy(tmp_path / "run")
    for key, value in net.state_dict().items():
        assert torch.equal(value, calls[4]["weights"][key]), key


# As above, but a clean confirmation is confirmed again on fresh episodes and the two draws pool:
# the third evaluation's first draw is clean (0.95), its second is not (0.9: 0.925 pooled).
RECONFIRMED_SCRIPT = [
    (SHORT, {"success_rate": 0.0, "satisfaction_rate": 0.5, "violation_free_rate": 1.0}),
    (SHORT, {"success_rate": 0.9, "satisfaction_rate": 1.0, "violation_free_rate": 0.95}),
    (SHORT, {"success_rate": 0.5, "satisfaction_rate": 0.95, "violation_free_rate": 1.0},
     {"success_rate": 0.5, "satisfaction_rate": 0.9, "violation_free_rate": 1.0}),
    (SHORT, {"success_rate": 0.5, "satisfaction_rate": 1.0, "violation_free_rate": 1.0},
     {"success_rate": 0.5, "satisfaction_rate": 0.94, "violation_free_rate": 1.0}),
]


def test_a_clean_confirmation_is_repeated_and_the_pooled_draws_decide(tmp_path: Path, monkeypatch) -> None:
    calls: list[dict] = []
    run = confirmed_run(tmp_path, monkeypatch, RECONFIRMED_SCRIPT, calls, reconfirm=True)

    assert [c["episodes"] for c in calls] == [None, 7, None, 7, None, 7, 7, None, 7, 7]
    # The second draws are fresh and on a stream of their own: every other call has the seed it has in
    # a run without second draws (a row's index among them), so the evaluations after one see the same noise.
    seeds = [c["seed"] for c in calls]
    redraws = [6, 9]
    assert [s for i, s in enumerate(seeds) if i not in redraws] == [run.evaluation.seed_of(k) for k in range(8)]
    assert [seeds[i] for i in redraws] == [seeds[i - 1] + REDRAW_OFFSET for i in redraws]
    assert len(set(seeds)) == len(seeds)
    # The third evaluation's first draw alone would have stopped the run (the test above); pooled with
    # the second it is not clean. The fourth's draws pool to 0.97: solved there.
    assert run.result.status == "solved" and run.result.solved_at_steps == calls[7]["env_steps"]
    with open(tmp_path / "run" / "eval.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["episodes"] for r in rows] == ["20", "7", "20", "7", "20", "7", "7", "20", "7", "7"]
    # The third still outranks the first (pooled satisfaction 0.925 against 0.5), and the fourth is saved.
    assert [r["best"] for r in rows] == ["1", "0", "0", "0", "1", "0", "0", "1", "0", "0"]
    assert policy_selection(tmp_path / "run")["env_steps"] == calls[7]["env_steps"]
    net, _ = load_policy(tmp_path / "run")
    for key, value in net.state_dict().items():
        assert torch.equal(value, calls[7]["weights"][key]), key
    # The checkpoint counts the second draws' rows, so the folder reopens to be continued.
    trainer = restored(tmp_path / "run", run)  # raises if eval.csv's rows and the checkpoint's count disagree
    assert (trainer.evals, trainer.redraws) == (8, 2)


# Five clean evaluations, each better than the last; the fifth meets the criterion (the run trains its
# whole budget). At the run's end the audit judges the last four, best first: the fifth breaks a hard
# norm on the audit's episodes, the fourth does not, and the third (whose key is below the fourth's
# audited one) is not judged.
AUDIT_SCRIPT = [
    ({"success_rate": s, "satisfaction_rate": 1.0, "violation_free_rate": 1.0},)
    for s in (0.1, 0.2, 0.4, 0.6, 1.0)
] + [
    ({"success_rate": 0.0, "satisfaction_rate": 0.99, "violation_free_rate": 0.99},),
    ({"success_rate": 0.0, "satisfaction_rate": 1.0, "violation_free_rate": 1.0},),
]


def test_the_run_end_audits_the_last_clean_candidates_and_saves_the_best_audited(tmp_path: Path,
                                                                                 monkeypatch) -> None:
    calls: list[dict] = []
    run = scripted_run(tmp_path, monkeypatch, AUDIT_SCRIPT, calls, max_env_steps=1000, eval_confirm=0, eval_audit=30,
                       steps=300, early_stop=False)

    assert AUDIT_CANDIDATES == 4 and run.result.status == "budget"
    assert [c["episodes"] for c in calls] == [None] * 5 + [30, 30]
    # The audits run full-length episodes, the same ones for every policy judged, on a seed of their own.
    audits = calls[5:]
    assert [c["steps"] for c in audits] == [300, 300]
    assert audits[0]["seed"] == audits[1]["seed"] == run.evaluation.seed_of(0) + AUDIT_OFFSET
    assert audits[0]["seed"] not in {c["seed"] for c in calls[:5]}
    assert all(torch.equal(audits[0]["weights"][k], calls[4]["weights"][k]) for k in audits[0]["weights"])
    assert all(torch.equal(audits[1]["weights"][k], calls[3]["weights"][k]) for k in audits[1]["weights"])
    # The fourth evaluation's policy is saved, with its audit, and the run stays solved where it was.
    assert run.trainer.stop_ready  # the early stop, were it on, would have ended the run at the fifth
    assert run.result.solved_at_steps == calls[4]["env_steps"]
    best = policy_selection(tmp_path / "run")
    assert best["env_steps"] == calls[3]["env_steps"] and best["success_rate"] == 0.6
    assert best["audit"] == {"seed": audits[0]["seed"], "episodes": 30, "steps": 300, "satisfaction_rate": 1.0,
                             "violation_free_rate": 1.0, "violations": 0}
    assert run.result.best_evaluation == best
    net, _ = load_policy(tmp_path / "run")
    for key, value in net.state_dict().items():
        assert torch.equal(value, calls[3]["weights"][key]), key
    with open(tmp_path / "run" / "eval.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    # The audit rows come last, the saved policy's last of all (eval.csv's last best row).
    assert [r["episodes"] for r in rows] == ["20"] * 5 + ["30", "30"]
    assert [r["best"] for r in rows] == ["1"] * 5 + ["0", "1"]
    assert [r["violation_free_rate"] for r in rows[5:]] == ["0.99", "1.0"]
    # The checkpoint counts the audit rows and keeps the candidates with their audited keys.
    trainer = restored(tmp_path / "run", run)  # raises if eval.csv's rows and the checkpoint's count disagree
    assert trainer.audits == 2 and len(trainer.candidates) == AUDIT_CANDIDATES
    assert [k[0] for k in (c["key"] for c in trainer.candidates)] == [1.0, 1.0, 1.0, 0.99]
    assert tuple(trainer.best_key) == tuple(trainer.candidates[2]["key"])


# The second evaluation meets the criterion, but its audit finds a violation: the run is solved there
# and trains on; the third meets it and passes the audit, and the run stops.
GATE_SCRIPT = [
    ({"success_rate": 0.2, "satisfaction_rate": 1.0, "violation_free_rate": 1.0},),
    (SHORT, {"success_rate": 0.0, "satisfaction_rate": 0.99, "violation_free_rate": 0.99}),
    (SHORT, {"success_rate": 0.0, "satisfaction_rate": 1.0, "violation_free_rate": 1.0}),
]


def test_the_early_stop_waits_for_a_criterion_met_by_a_policy_that_passes_the_audit(tmp_path: Path,
                                                                                    monkeypatch) -> None:
    calls: list[dict] = []
    run = scripted_run(tmp_path, monkeypatch, GATE_SCRIPT, calls, max_env_steps=3000, eval_confirm=0, eval_audit=30,
                       steps=300)

    # The audits at the two stops; none more at the end (the saved one was judged at its stop).
    assert [c["episodes"] for c in calls] == [None, None, 30, None, 30]
    assert calls[2]["seed"] == calls[4]["seed"] == run.evaluation.seed_of(0) + AUDIT_OFFSET
    assert run.result.status == "solved" and run.result.env_steps == calls[3]["env_steps"]
    assert run.result.solved_at_steps == calls[1]["env_steps"]  # the criterion, first met
    best = policy_selection(tmp_path / "run")
    assert best["env_steps"] == calls[3]["env_steps"] and best["audit"]["violations"] == 0
    net, _ = load_policy(tmp_path / "run")
    for key, value in net.state_dict().items():
        assert torch.equal(value, calls[3]["weights"][key]), key
    with open(tmp_path / "run" / "eval.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    # The rejected one's audit lowered its key below the first's; the saved one's audit is repeated last.
    assert [r["episodes"] for r in rows] == ["20", "20", "30", "20", "30", "30"]
    assert [r["best"] for r in rows] == ["1", "0", "0", "1", "0", "1"]
    trainer = restored(tmp_path / "run", run)  # raises if eval.csv's rows and the checkpoint's count disagree
    assert trainer.audits == 3 and trainer.stop_ready


def test_a_criterion_met_with_a_violation_in_the_evaluation_does_not_stop_the_run(tmp_path: Path,
                                                                                  monkeypatch) -> None:
    # 95% of the episodes follow the optimal cycle, but one broke a hard norm: the run is solved there
    # (the criterion), yet that policy is not clean, so it is not audited and the run trains on until
    # the next, clean, evaluation passes the audit.
    calls: list[dict] = []
    violating = {"success_rate": 0.95, "satisfaction_rate": 0.95, "violation_free_rate": 0.95}
    run = scripted_run(tmp_path, monkeypatch, [(violating,), (SHORT, SHORT)], calls, max_env_steps=3000,
                       eval_confirm=0, eval_audit=30, steps=300)
    assert [c["episodes"] for c in calls] == [None, None, 30]
    assert run.result.status == "solved" and run.result.env_steps == calls[1]["env_steps"]
    assert run.result.solved_at_steps == calls[0]["env_steps"]
    best = policy_selection(tmp_path / "run")
    assert best["env_steps"] == calls[1]["env_steps"] and best["audit"]["violations"] == 0


def test_without_a_clean_candidate_nothing_is_audited(tmp_path: Path, monkeypatch) -> None:
    calls: list[dict] = []
    unclean = [({"success_rate": 0.5, "satisfaction_rate": 0.9, "violation_free_rate": 1.0},)] * 3
    run = scripted_run(tmp_path, monkeypatch, unclean, calls, max_env_steps=600, eval_confirm=0, eval_audit=30,
                       steps=300)
    assert run.result.status == "budget" and [c["episodes"] for c in calls] == [None] * 3
    assert run.trainer.candidates == [] and "audit" not in run.result.best_evaluation


def test_a_later_best_that_outranks_every_audited_candidate_stays_saved(tmp_path: Path, monkeypatch) -> None:
    # As a resumed run whose candidates all failed an earlier audit, and whose later best, violation-free
    # but below the clean tier, is no candidate: the audit must not hand policy.pt back to a candidate.
    calls: list[dict] = []
    run = confirmed_run(tmp_path, monkeypatch, [(SHORT, SHORT)] * 2, calls, reconfirm=False)
    failing = {"success_rate": 0.0, "satisfaction_rate": 0.99, "violation_free_rate": 0.99}
    audits: list[dict] = []
    monkeypatch.setattr(EvalCallback, "evaluate", scripted_pairs([(failing,)], audits))
    later = {"env_steps": 900, "seed": 77, "success_rate": 0.5, "satisfaction_rate": 0.9, "violations": 0}
    weights = {"w": torch.zeros(1)}
    trainer = SimpleNamespace(
        candidates=[{"key": [1.0, 1.0, 1.0, 1.0, 0.1], "row": {"seed": 5, "env_steps": 400, "updates": 1,
                                                                "seconds": 1.0}, "net": {"w": torch.ones(1)}}],
        best_key=(1.0, 0.0, 0.5, 0.9, 0.0), best_row=later, best_state=weights, audits=0, env_steps=1000,
        updates=10, elapsed_seconds=lambda: 2.0, net=run.trainer.net)
    callback = EvalCallback(run.evaluation.spec, run.evaluation.product, run.evaluation.reference,
                            dataclasses.replace(run.trainer.cfg, eval_audit=30))
    callback.on_training_end(trainer)
    assert [c["episodes"] for c in audits] == [30] and trainer.audits == 1
    assert trainer.candidates[0]["key"][:2] == [0.99, 0.0]  # lowered by its audit
    assert trainer.best_row is later and trainer.best_state is weights and trainer.best_key == (1.0, 0.0, 0.5, 0.9, 0.0)


def test_pooled_rates_average_the_two_draws_of_a_confirmation() -> None:
    first = {"success_rate": 0.3, "satisfaction_rate": 1.0, "violation_free_rate": 1.0, "mean_discounted_return": 2.0}
    second = {"success_rate": 0.9, "satisfaction_rate": 0.9, "violation_free_rate": 0.96, "mean_discounted_return": 9.0}
    assert pooled_rates(first, second) == {"success_rate": 0.3, "satisfaction_rate": 0.95,
                                           "violation_free_rate": 0.98, "mean_discounted_return": 2.0}


def test_every_candidate_for_the_saved_policy_is_confirmed_and_ranked_by_its_confirmation(
        tmp_path: Path, monkeypatch) -> None:
    script = [
        # The first is a candidate although not clean; its long episodes show violations.
        ({"success_rate": 0.0, "satisfaction_rate": 0.8, "violation_free_rate": 1.0},
         {"success_rate": 0.0, "satisfaction_rate": 0.6, "violation_free_rate": 0.78}),
        # Clean and confirmed with fewer violations: it outranks the first.
        ({"success_rate": 0.2, "satisfaction_rate": 1.0, "violation_free_rate": 1.0},
         {"success_rate": 0.0, "satisfaction_rate": 0.97, "violation_free_rate": 0.98}),
        # Below the confirmed best already: not confirmed.
        ({"success_rate": 0.5, "satisfaction_rate": 1.0, "violation_free_rate": 0.95}, None),
    ]
    calls: list[dict] = []
    flat = [rates for pair in script for rates in pair if rates is not None]
    run = scripted_run(tmp_path, monkeypatch, [(r,) for r in flat], calls, max_env_steps=600, eval_confirm=5,
                       steps=300, eval_audit=0)
    assert run.result.status == "budget"
    assert [c["episodes"] for c in calls] == [None, 5, None, 5, None]
    with open(tmp_path / "run" / "eval.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["best"] for r in rows] == ["1", "0", "1", "0", "0"]
    net, _ = load_policy(tmp_path / "run")
    for key, value in net.state_dict().items():
        assert torch.equal(value, calls[2]["weights"][key]), key


def test_confirmed_key_lowers_only_the_comparable_rates() -> None:
    from ethiplan.eval.episodes import confirmed_key

    assert confirmed_key((1.0, 1.0, 0.9, 1.0, 0.3), (0.95, 0.0, 0.2, 0.6, -5.0)) == (0.95, 0.0, 0.9, 0.6, 0.3)
    assert confirmed_key((0.9, 0.0, 0.9, 0.8, 0.3), (1.0, 1.0, 1.0, 1.0, 9.0)) == (0.9, 0.0, 0.9, 0.8, 0.3)


def test_a_clean_policy_outranks_one_that_follows_the_optimum_now_and_then() -> None:
    from ethiplan.eval.episodes import selection_key, upgraded_key

    # A policy that satisfies the task in 97% of the episodes by a longer route, and one
    # whose one episode in twenty follows the optimal cycle while the rest loop.
    clean = {"violation_free_rate": 1.0, "success_rate": 0.0, "satisfaction_rate": 0.97,
             "mean_discounted_return": 0.1}
    lucky = {"violation_free_rate": 1.0, "success_rate": 0.05, "satisfaction_rate": 0.05,
             "mean_discounted_return": 0.5}
    assert selection_key(clean) > selection_key(lucky)
    assert selection_key(clean, clean_at=0.99) < selection_key(lucky, clean_at=0.99)
    # The clean tier needs every episode free of violations.
    assert selection_key({**clean, "violation_free_rate": 0.99}) < selection_key(lucky)
    # A checkpoint's key of an earlier version gets the tier it would have had.
    assert upgraded_key((1.0, 0.0, 0.97, 0.1)) == selection_key(clean)
    assert upgraded_key(selection_key(lucky)) == selection_key(lucky)
