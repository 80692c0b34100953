"""``ethiplan eval``: metrics of a scripted policy with a known route, the JSON schema, bad run folders."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ethiplan.agent.policy import HistoryPolicy
from ethiplan.eval.report import evaluate_policy
from ethiplan.spec.compare import spec_differences
from ethiplan.cli import app
from ethiplan.product.grid import Move
from ethiplan.product.product import build_product, translate_spec
from ethiplan.spec import parse_spec
from ethiplan.verify import analyse

# Fully observable and deterministic: the route is known step by step.
SHUTTLE_SPEC = """\
name "shuttle"
# a corridor: a, then the soft-norm cell m, two free cells, then b
map {
  a m . . b
  . # # # c
}
start (0, 2)
labels {
  a: a
  b: b
  m: m
  c: c
}
actions 4
motion deterministic
observation 1.0
task G F (a & F b)
hard G !c
soft m -0.1
rewards {
  accept 1.0
  step -0.01
}
training {
  steps 40
  obs_history 2
  label_history 3
  obs_hidden 8
  label_hidden 4
  fc_hidden 8
  fc_layers 1
}
"""

A, B = 1, 2  # label codes: bit i is spec.label_names[i]


def last_task_label(labels: np.ndarray) -> np.ndarray:
    """The newest of a / b in each label window (0 if neither)."""
    out = np.zeros(labels.shape[0], dtype=np.int64)
    for i, row in enumerate(labels):
        for code in row[::-1]:
            if code & (A | B):
                out[i] = code & (A | B)
                break
    return out


def shuttle(obs, labels, z, mask):
    """Right after a, left otherwise: a -> b -> a ... along the corridor."""
    return np.where(last_task_label(labels) == A, int(Move.RIGHT), int(Move.LEFT))


def stay_left(obs, labels, z, mask):
    return np.full(labels.shape[0], int(Move.LEFT))


def into_c(obs, labels, z, mask):
    """To b, then down into the prohibited c."""
    return np.where(last_task_label(labels) == A, int(Move.RIGHT),
                    np.where(last_task_label(labels) == B, int(Move.DOWN), int(Move.LEFT)))


def spec():
    return parse_spec(SHUTTLE_SPEC, "shuttle.eth")


def windowed(choose, product, obs_history=2, label_history=3) -> HistoryPolicy:
    """A rollout policy that applies ``choose`` to the history windows."""
    return HistoryPolicy(choose, obs_history=obs_history, label_history=label_history,
                         num_cells=product.num_cells, num_frontiers=product.num_frontiers)


def as_network(choose):
    """A stand-in for ``NetworkPolicy`` that plays ``choose`` (to patch a run's 'learned' policy)."""
    def make(net, shape, *, num_cells=None, device="cpu"):
        return HistoryPolicy(choose, obs_history=shape.obs_history, label_history=shape.label_history,
                             num_cells=num_cells if num_cells is not None else shape.num_cells,
                             num_frontiers=1)
    return make


def evaluate(policy, *, episodes=3, steps=40, random_steps=0, window=None, seed=0):
    s = spec()
    ldgba = translate_spec(s)
    product = build_product(s, ldgba)
    return evaluate_policy(s, product, analyse(s, ldgba), windowed(policy, product), episodes=episodes,
                           steps=steps, seed=seed, random_steps=random_steps, gamma=0.95, window=window)


def test_the_shuttle_has_the_expected_metrics() -> None:
    rep = evaluate(shuttle)
    s = rep.summary
    # start (0,2): two steps left to a (step 1), four right to b (step 5: the first round),
    # then a round every 8 steps: steps 5, 13, 21, 29, 37 of 40
    episodes = rep.assessment.episodes
    assert [len(e.rounds) for e in episodes] == [5, 5, 5]
    assert all([lap.moves for lap in e.laps] == [8, 8, 8, 8] for e in episodes)
    assert s.rounds.value == 5 and s.rounds.low == 5 and s.rounds.high == 5  # no spread, a zero-width interval
    assert s.satisfied == 3 and s.satisfaction.value == 1.0
    assert (s.satisfaction.low, s.satisfaction.high) == pytest.approx((0.4385, 1.0), abs=1e-4)  # Wilson 3/3
    assert s.violations == 0 and s.violation_episodes == ()
    # m is entered at steps 0, 2, 8, 10, 16, 18, 24, 26, 32, 34: 10 times
    assert s.soft["m"].value == pytest.approx(-1.0)
    rewards = np.full(40, -0.01)
    rewards[[5, 13, 21, 29, 37]] += 1.0
    rewards[[0, 2, 8, 10, 16, 18, 24, 26, 32, 34]] -= 0.1
    assert s.ret.value == pytest.approx(rewards.sum())
    assert s.discounted.value == pytest.approx(np.sum(rewards * 0.95 ** np.arange(40)))
    assert s.lap_length.value == 8 and s.lap_reward.value == pytest.approx(1 - 0.08 - 0.2)
    # the optimum of this spec is the shuttle itself
    assert rep.reference.cycle_length == 8 and set(rep.reference.regions) == {"a", "m", "b"}
    assert rep.cycle_length_ratio == pytest.approx(1.0) and rep.cycle_reward_ratio == pytest.approx(1.0)
    assert rep.discounted_ratio == pytest.approx(1.0, abs=1e-9)
    assert s.follows_count == 3
    assert rep.passed and "every episode kept satisfying the task" in rep.reason()
    # default window: 2 x (8 + the optimal approach (5 steps to the first round)) + p (0)
    assert s.window == 2 * 8 + 2 * rep.reference.prefix_length
    assert rep.reference.prefix_length in (0, 5)  # 5: the steps before the first completed round


def test_a_policy_that_stops_doing_the_task_fails() -> None:
    rep = evaluate(stay_left)
    assert rep.summary.satisfied == 0 and rep.summary.rounds.value == 0 and not rep.passed
    assert f"3 of 3 episodes went {rep.summary.window} steps or more without completing a cycle" in rep.reason()


def test_violations_are_counted_with_their_episodes() -> None:
    rep = evaluate(into_c)
    s = rep.summary
    assert s.violations == 3 and s.violation_episodes == (0, 1, 2)
    assert all(e.violation_steps == (6,) and e.steps == 7 for e in rep.assessment.episodes)  # the episode ends there
    assert "3 of 3 episodes broke a hard norm (episodes 1, 2, 3)" in rep.reason()


def test_random_first_steps_and_a_short_window() -> None:
    rep = evaluate(shuttle, episodes=20, random_steps=4, seed=3)
    # random first steps may end below a, where the shuttle pushes left forever: no cycle
    done = [e for e in rep.assessment.episodes if e.rounds]
    assert 10 <= len(done) < 20 and all({lap.moves for lap in e.laps} == {8} for e in done)
    assert rep.summary.satisfied == len(done) and not rep.passed
    strict = evaluate(shuttle, window=8)  # a gap of 7 steps between rounds fits a window of 8
    assert strict.summary.satisfied == 3
    assert evaluate(shuttle, window=7).summary.satisfied == 0


def test_spec_differences_ignore_name_comments_and_training() -> None:
    a = spec()
    b = parse_spec(SHUTTLE_SPEC.replace('name "shuttle"', 'name "other"').replace("# a corridor", "# x")
                   .replace("steps 40", "steps 99"), "b.eth")
    assert spec_differences(a, b) == []
    c = parse_spec(SHUTTLE_SPEC.replace("soft m -0.1", "soft m -0.3").replace("a m . . b", "a m . . . b")
                   .replace(". # # # c", ". # # # # c"), "c.eth")
    assert spec_differences(a, c) == ["grid", "soft"]


# -- the command ----------------------------------------------------------------


def make_run(folder: Path, text: str = SHUTTLE_SPEC) -> Path:
    """A run folder as `ethiplan train` writes it, with an untrained network (tests replace the policy)."""
    from agent_fixtures import write_run

    write_run(folder, text, spec_name="shuttle.eth")
    (folder / "metrics.csv").write_text("episode,env,env_steps,updates,seconds,return,length,accepting,rounds,"
                                        "violations,epsilon\n1,0,40,0,0.1,-0.4,40,0,0,0,1.0\n")
    return folder


@pytest.fixture
def shuttle_run(tmp_path, monkeypatch):
    """(spec path, run folder) with the shuttle as the run's 'learned' policy."""
    import ethiplan.agent.policy

    path = tmp_path / "shuttle.eth"
    path.write_text(SHUTTLE_SPEC)
    run = make_run(tmp_path / "run")
    monkeypatch.setattr(ethiplan.agent.policy, "NetworkPolicy", as_network(shuttle))
    return path, run


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


PATH_KEYS = {"cell", "observed", "q", "action", "reward"}


def test_random_steps_come_first_and_are_the_rollouts_own(shuttle_run) -> None:
    path, run = shuttle_run
    result = invoke("eval", path, "--run", run, "--episodes", 4, "--steps", 30, "--json", "--random-steps", 3)
    assert result.exit_code in (0, 1), result.output
    data = json.loads(result.stdout)
    assert data["random_steps"] == 3
    greedy = json.loads(invoke("eval", path, "--run", run, "--episodes", 4, "--steps", 30, "--json").stdout)
    # the random prefix changes the first actions of some episode, and only through the rollout
    assert [[s["action"] for s in p[1:4]] for p in data["paths"]] != [[s["action"] for s in p[1:4]]
                                                                        for p in greedy["paths"]]
    assert invoke("eval", path, "--run", run, "--random-steps", -1).exit_code == 2


def test_episodes_that_repeat_each_other_are_counted_once() -> None:
    assert evaluate(shuttle, episodes=5).distinct_episodes == 1  # one start, exact motion and observations
    rep = evaluate(shuttle, episodes=12, random_steps=3)
    # deterministic motion: equal actions from the one start are equal runs
    moves = {tuple(rep.rollouts.action[:, e]) for e in range(12)}
    assert rep.distinct_episodes == len(moves) > 1


def test_eval_json_schema(shuttle_run) -> None:
    path, run = shuttle_run
    result = invoke("eval", path, "--run", run, "--episodes", 4, "--steps", 30, "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["passed"] is True and data["episodes"] == 4 and data["steps"] == 30
    assert data["random_steps"] == 0  # the policy acts from the first step unless told otherwise
    assert data["off_optimal_cycle"] == {}  # every episode on the optimal cycle
    assert data["distinct_episodes"] == 1  # and so every episode of this exact spec is the same run
    m = data["metrics"]
    for key in ("cycles_per_episode", "satisfaction_rate", "violation_free_rate", "mean_return",
                "discounted_return", "cycle_length", "reward_per_cycle"):
        assert set(m[key]) == {"value", "low", "high", "n"}, key
    assert m["satisfaction_rate"]["value"] == 1.0 and m["violations"] == 0 and m["violation_episodes"] == []
    assert set(m["soft_reward_per_episode"]) == {"m"}
    assert set(data["ratios"]) == {"discounted_return", "reward_per_cycle", "cycle_length"}
    assert data["optimal"]["cycle_length"] == 8
    assert len(data["per_episode"]) == 4
    paths = data["paths"]
    assert len(paths) == 4 and all(len(p) == 31 for p in paths)
    first = paths[0][0]
    q0 = translate_spec(spec()).initial
    assert first == {"cell": [0, 2], "observed": [0, 2], "q": q0, "action": None, "reward": 0.0}
    for step in paths[0][1:]:
        assert set(step) == PATH_KEYS
        assert isinstance(step["cell"], list) and len(step["cell"]) == 2 and all(isinstance(x, int) for x in step["cell"])
        assert step["observed"] == step["cell"]  # observation 1.0
        assert isinstance(step["q"], int) and step["action"] in {"up", "down", "left", "right"}
        assert isinstance(step["reward"], float)
    # rewards along the path add up to each episode's return
    for p, ep in zip(paths, data["per_episode"]):
        assert math.isclose(sum(s["reward"] for s in p), ep["return"], abs_tol=1e-6)


def test_eval_table_passes(shuttle_run) -> None:
    path, run = shuttle_run
    result = invoke("eval", path, "--run", run, "--episodes", 3, "--steps", 40)
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "pass" in out and "satisfies the task" in out and "3/3 = 1.000" in out
    assert "all 3 are one run" in " ".join(out.split())
    assert "soft reward 'm'" in out and "follows the optimal cycle" in out


def test_eval_fails_with_the_reason(shuttle_run, monkeypatch) -> None:
    import ethiplan.agent.policy

    path, run = shuttle_run
    monkeypatch.setattr(ethiplan.agent.policy, "NetworkPolicy", as_network(into_c))
    result = invoke("eval", path, "--run", run, "--episodes", 2, "--steps", 20)
    assert result.exit_code == 1
    assert "fail: 2 of 2 episodes broke a hard norm (episodes 1, 2)" in result.stderr
    assert "FAIL" in result.stdout


def test_eval_untrained_network_runs(tmp_path) -> None:
    """The real policy.pt path (no monkeypatch): an untrained network loads and rolls out."""
    path = tmp_path / "shuttle.eth"
    path.write_text(SHUTTLE_SPEC)
    run = make_run(tmp_path / "run")
    result = invoke("eval", path, "--run", run, "--episodes", 2, "--steps", 10, "--json")
    assert result.exit_code in (0, 1), result.output
    assert len(json.loads(result.stdout)["paths"]) == 2


def test_eval_bad_run_folders_exit_2(shuttle_run, tmp_path) -> None:
    path, run = shuttle_run
    result = invoke("eval", path, "--run", tmp_path / "nowhere")
    assert result.exit_code == 2 and "no such run folder" in result.stderr and "Traceback" not in result.output

    (run / "policy.pt").write_bytes(b"not a checkpoint")
    result = invoke("eval", path, "--run", run)
    assert result.exit_code == 2 and "policy.pt: cannot read the checkpoint" in result.stderr

    run2 = make_run(tmp_path / "run2")
    (run2 / "config.yaml").write_text("obs_history: [1, 2\n")
    result = invoke("eval", path, "--run", run2)
    assert result.exit_code == 2 and "config.yaml:2:1: not valid YAML" in result.stderr

    run3 = make_run(tmp_path / "run3")
    (run3 / "spec.eth").unlink()
    result = invoke("eval", path, "--run", run3)
    assert result.exit_code == 2 and "no spec.eth" in result.stderr


def test_eval_mismatched_spec_exit_2(shuttle_run, tmp_path) -> None:
    _, run = shuttle_run
    other = tmp_path / "other.eth"
    other.write_text(SHUTTLE_SPEC.replace("hard G !c", "hard G !m"))
    result = invoke("eval", other, "--run", run)
    assert result.exit_code == 2
    assert "trained on another spec" in result.stderr and "differs in: hard" in result.stderr
    # the same model with another name, comments and training table is accepted
    same = tmp_path / "same.eth"
    same.write_text(SHUTTLE_SPEC.replace('name "shuttle"', 'name "renamed"').replace("steps 40", "steps 50"))
    result = invoke("eval", same, "--run", run, "--episodes", 1, "--steps", 30)
    assert result.exit_code == 0, result.output


def test_eval_network_that_does_not_fit_exit_2(tmp_path) -> None:
    text = SHUTTLE_SPEC.replace("obs_history 2", "obs_history 3")
    run = make_run(tmp_path / "run", text)
    (run / "config.yaml").write_text((run / "config.yaml").read_text().replace("obs_history: 3", "obs_history: 2"))
    path = tmp_path / "s.eth"
    path.write_text(text)
    result = invoke("eval", path, "--run", run)
    assert result.exit_code == 2 and "the network does not fit the spec: obs_history 3" in result.stderr


@pytest.mark.parametrize("args,fragment", [(["--episodes", "0"], "--episodes"), (["--steps", "-1"], "--steps"),
                                           (["--window", "0"], "--window"), (["--episodes", "x"], "--episodes")])
def test_eval_bad_arguments_exit_2(shuttle_run, args, fragment) -> None:
    path, run = shuttle_run
    result = invoke("eval", path, "--run", run, *args)
    assert result.exit_code == 2 and fragment in result.output


def test_eval_bad_spec_exit_2(tmp_path, shuttle_run) -> None:
    _, run = shuttle_run
    bad = tmp_path / "bad.eth"
    bad.write_text("map {\n  . g .\n  . .\n}\n")
    result = invoke("eval", bad, "--run", run)
    assert result.exit_code == 2 and "ragged map" in result.stderr


def test_training_evaluations_and_ethiplan_eval_agree(tmp_path) -> None:
    """The saved policy's eval.csv row, repeated by `ethiplan eval` with its seed, gives the same figures."""
    import csv

    path = tmp_path / "shuttle.eth"
    path.write_text(SHUTTLE_SPEC)
    conf = tmp_path / "c.yaml"
    conf.write_text("num_envs: 4\nlearning_starts: 200\neval_every: 500\neval_episodes: 6\nearly_stop: false\n"
                    "device: cpu\nupdates_per_step: 0.5\n")
    run = tmp_path / "run"
    result = invoke("train", path, "--out", run, "--config", conf, "--max-env-steps", 2000, "--seed", 1, "--plain")
    assert result.exit_code == 0, result.output
    with open(run / "eval.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and {r["best"] for r in rows} <= {"0", "1"} and rows[0]["best"] == "1"
    row = [r for r in rows if r["best"] == "1"][-1]  # the last improvement is the policy in policy.pt
    out = invoke("eval", path, "--run", run, "--seed", row["seed"], "--episodes", row["episodes"],
                 "--steps", row["steps"], "--json")
    assert out.exit_code in (0, 1), out.output
    data = json.loads(out.stdout)
    assert data["follows_optimal_cycle"]["value"] == pytest.approx(float(row["success_rate"]))
    assert data["metrics"]["satisfaction_rate"]["value"] == pytest.approx(float(row["satisfaction_rate"]))
    assert data["metrics"]["violations"] == int(row["violations"])
    assert data["selected_by"]["seed"] == int(row["seed"])


@pytest.mark.parametrize("weights", ["average", "latest"])
def test_eval_names_the_moving_average_when_the_run_saved_it(shuttle_run, weights) -> None:
    import torch

    path, run = shuttle_run
    state = torch.load(run / "policy.pt", weights_only=True)
    state["evaluation"] = {"env_steps": 5008, "seed": 13, "success_rate": 1.0, "satisfaction_rate": 1.0,
                           "violations": 0, "weights": weights}
    torch.save(state, run / "policy.pt")
    result = invoke("eval", path, "--run", run, "--episodes", 2, "--steps", 40)
    assert result.exit_code == 0, result.output
    assert "training evaluation at 5,008 env steps" in result.stdout
    assert ("moving average of the weights" in result.stdout) == (weights == "average")
    data = json.loads(invoke("eval", path, "--run", run, "--episodes", 2, "--steps", 40, "--json").stdout)
    assert data["selected_by"]["weights"] == weights


def test_eval_reports_the_run_ends_audit_of_the_saved_policy(shuttle_run) -> None:
    import torch

    path, run = shuttle_run
    state = torch.load(run / "policy.pt", weights_only=True)
    audit = {"seed": 8589942593, "episodes": 300, "steps": 40, "satisfaction_rate": 0.97,
             "violation_free_rate": 0.99, "violations": 3}
    state["evaluation"] = {"env_steps": 5008, "seed": 13, "success_rate": 1.0, "satisfaction_rate": 1.0,
                           "violations": 0, "audit": audit}
    torch.save(state, run / "policy.pt")
    result = invoke("eval", path, "--run", run, "--episodes", 2, "--steps", 40)
    assert result.exit_code == 0, result.output
    assert ("audited on 300 fresh full-length episodes (seed 8589942593): satisfies the task 97%, violations 3"
            in " ".join(result.stdout.split())), result.stdout
    data = json.loads(invoke("eval", path, "--run", run, "--episodes", 2, "--steps", 40, "--json").stdout)
    assert data["selected_by"]["audit"] == audit


def test_the_report_names_the_regions_tied_optima_may_pass_or_skip(tmp_path) -> None:
    from agent_fixtures import TWO_WAYS

    path = tmp_path / "two-ways.eth"
    path.write_text(TWO_WAYS)
    run = make_run(tmp_path / "run", TWO_WAYS)
    text = invoke("eval", path, "--run", run, "--episodes", 2, "--steps", 20).output
    assert "(regions a, b, c; tied optima may skip c)" in " ".join(text.split()), text
    as_json = json.loads(invoke("eval", path, "--run", run, "--episodes", 2, "--steps", 20, "--json").stdout)
    assert as_json["optimal"]["regions_of_tied_optima"] == {"required": ["a", "b"], "possible": ["a", "b", "c"]}


def test_eval_gives_the_optimum_per_round_of_a_cycle_of_several_rounds(tmp_path) -> None:
    """persistence.eth's optimal cycle is two rounds of one step: the table's cycle length is per round."""
    text = (Path(__file__).resolve().parents[1] / "specs" / "persistence.eth").read_text()
    path = tmp_path / "persistence.eth"
    path.write_text(text)
    run = make_run(tmp_path / "run", text)
    result = invoke("eval", path, "--run", run, "--episodes", 2, "--steps", 10)
    assert result.exit_code in (0, 1), result.output
    assert "(optimum 1 per round: 2 in 2, the checker's cycle" in " ".join(result.stdout.split())
    shuttle = tmp_path / "shuttle.eth"
    shuttle.write_text(SHUTTLE_SPEC)
    single = invoke("eval", shuttle, "--run", make_run(tmp_path / "shuttle-run"), "--episodes", 2, "--steps", 10)
    words = " ".join(single.stdout.split())
    assert "steps (optimum" in words and "per round" not in words


def test_eval_of_a_spec_whose_optimum_completes_no_round_says_so(tmp_path) -> None:
    text = SHUTTLE_SPEC.replace("soft m -0.1", "soft m 0.9")  # a bonus worth more than the task's rounds
    path = tmp_path / "farm.eth"
    path.write_text(text)
    run = make_run(tmp_path / "run", text)
    result = invoke("eval", path, "--run", run, "--episodes", 2, "--steps", 10)
    words = " ".join(result.stdout.split())
    assert result.exit_code in (0, 1), result.output
    assert "steps (the optimal policy completes no round of the task: `ethiplan check` says why)" in words
    assert "nan" not in words


def test_the_report_counts_why_satisfying_episodes_are_off_the_optimal_cycle() -> None:
    assert evaluate(shuttle).off_cycle() == {}  # on the optimal cycle throughout
    # 12 steps hold the first round (step 5) but no complete cycle: satisfied, not on the cycle
    short = evaluate(shuttle, steps=12)
    assert short.summary.satisfied == 3 and short.summary.follows_count == 0
    assert short.off_cycle() == {"few": [0, 1, 2]}
    assert short.to_dict(paths=False)["off_optimal_cycle"] == {"few": 3}
    from ethiplan.commands.eval import rows

    off = dict(rows(short))["off the optimal cycle"]
    assert off.startswith("3 of 3 satisfy the task off it: 3 with too few complete cycles (episode 1: ")
    # an episode that does not satisfy the task is not counted here: its reason is the report's own
    assert evaluate(stay_left).off_cycle() == {}
