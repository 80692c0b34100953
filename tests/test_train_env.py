"""train_env: ethiplan's learner on wrapped Gymnasium envs (Discrete and Box observations), its run
folder, the saved policy, the verdicts and the selection of the best evaluation."""

from __future__ import annotations

import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import ethiplan
from ethiplan.agent.history import observed_cells
from ethiplan.agent.replay import Replay
from ethiplan.agent.sources import SourceError, vector_source
from ethiplan.errors import RunFolderError
from ethiplan.eval.wrapped import env_selection_key, episode_satisfied
from ethiplan.gymtrain import load_env_policy
from ethiplan.wrappers import NormProduct

N_CELLS = 7
GOAL = 3


class Corridor(gym.Env):
    """Cells ``0..6``: holes at both ends, the goal in the middle (cell 3), a start in cell 1 or 5
    (uniformly). Action 0 goes left, 1 right, and slips the other way with probability 0.05.
    A hole or the goal ends the episode, so the policy must go right on the left side and left
    on the right side.

    ## Observation Space
    ``Discrete(7)`` (the cell), or with ``box=True`` ``Box(0, 1, (2,))`` (the cell / 6 and a constant 1).
    """

    def __init__(self, box: bool = False) -> None:
        self.box = box
        self.action_space = spaces.Discrete(2)
        self.observation_space = (spaces.Box(0.0, 1.0, (2,), dtype=np.float32) if box
                                  else spaces.Discrete(N_CELLS))
        self.cell = 1

    def _obs(self):
        return np.array([self.cell / (N_CELLS - 1), 1.0], dtype=np.float32) if self.box else self.cell

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cell = 1 if self.np_random.random() < 0.5 else N_CELLS - 2
        return self._obs(), {"cell": self.cell}

    def step(self, action):
        move = 1 if int(action) == 1 else -1
        if self.np_random.random() < 0.05:
            move = -move
        self.cell = min(max(self.cell + move, 0), N_CELLS - 1)
        return self._obs(), 0.0, self.cell in (0, GOAL, N_CELLS - 1), False, {"cell": self.cell}


def corridor_labels(obs, info):
    return {"hole"} if info["cell"] in (0, N_CELLS - 1) else {"goal"} if info["cell"] == GOAL else set()


def make_corridor(box: bool = False, step_cost: float = -0.05):
    return NormProduct(gym.wrappers.TimeLimit(Corridor(box), max_episode_steps=20), corridor_labels,
                       "F goal", hard="G !hole", step_cost=step_cost)


SMALL = {"num_envs": 4, "learning_starts": 200, "epsilon_decay_steps": 2000, "max_env_steps": 6000,
         "eval_every": 500, "eval_episodes": 8, "obs_history": 2, "label_history": 1, "obs_hidden": 16,
         "label_hidden": 4, "fc_hidden": 32, "gamma": 0.9, "device": "cpu", "log_every": 10**6}


def rows_of(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("box", [False, True], ids=["discrete", "box"])
def test_learns_the_corridor_and_the_run_folder_reopens(tmp_path, box):
    out = tmp_path / "run"
    make = lambda: make_corridor(box)  # noqa: E731
    # Seed 2: the untrained network satisfies the task in half of the episodes only.
    res = ethiplan.train_env(make, {**SMALL, "seed": 2}, out=out, satisfaction=0.85, consecutive=2)
    assert res.status == "solved" and res.solved_at_steps <= 6000
    # the moves are inputs (action_inputs): a vector's one-hot over 2 actions + 1 slots appended
    assert res.policy.shape.move_slots == 3 and res.policy.shape.obs_features == (3 + 3 if box else 0)
    names = {p.name for p in out.iterdir()}
    assert {"run.json", "config.yaml", "metrics.csv", "eval.csv", "policy.pt", "checkpoint.pt"} <= names
    assert "spec.eth" not in names
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["env"]["task"] == "F goal" and manifest["env"]["label_names"] == ["goal", "hole"]
    assert "train_env" in (out / "config.yaml").read_text()

    # The saved policy reopens as it was: re-evaluated on its evaluation's seed and episodes,
    # it gives that row's figures.
    policy = load_env_policy(out)
    row = policy.evaluation
    assert row["env_steps"] == res.best_evaluation["env_steps"]
    again = policy.evaluate(make, row["episodes"], seed=row["seed"], steps=row["steps"], gamma=0.9).rates()
    assert again["satisfaction_rate"] == pytest.approx(row["satisfaction_rate"])
    assert again["mean_return"] == pytest.approx(row["mean_return"], abs=1e-6)
    if not box:  # the greedy action goes towards the goal (windows: the padding, then the cell)
        cells = np.array([1, 2, 4, 5])
        windows = np.stack([np.full_like(cells, N_CELLS), cells], 1)
        assert list(policy.choose(windows, np.zeros((4, 1), dtype=np.int64))) == [1, 1, 0, 0]
    metrics = rows_of(out / "metrics.csv")
    assert metrics and int(metrics[-1]["env_steps"]) <= res.env_steps


def test_the_saved_policy_is_the_best_evaluated_one(tmp_path):
    out = tmp_path / "run"
    ethiplan.train_env(make_corridor, {**SMALL, "seed": 2, "max_env_steps": 4000, "early_stop": False}, out=out,
                       satisfaction=0.85)
    evals = rows_of(out / "eval.csv")
    keys = [env_selection_key({k: float(r[k]) for k in ("satisfaction_rate", "violation_free_rate", "mean_return")},
                              0.85) for r in evals]
    assert len(evals) == 8 and len(set(keys)) > 2
    first_best = keys.index(max(keys))
    # ``best`` marks each evaluation that improved on all before it; the last one is the saved policy.
    marked = [i for i, r in enumerate(evals) if int(r["best"])]
    assert marked[-1] == first_best
    assert all(keys[i] > max(keys[:i], default=(-1,)) for i in marked)
    assert load_env_policy(out).evaluation["env_steps"] == int(evals[first_best]["env_steps"])


def test_same_seed_same_run_other_seed_other_run():
    def run(seed):
        res = ethiplan.train_env(make_corridor, {**SMALL, "seed": seed, "max_env_steps": 1200,
                                                 "early_stop": False})
        return [{k: v for k, v in r.items() if k != "seconds"} for r in res.metrics], res.last_evaluation

    (a, ea), (b, eb), (c, _) = run(3), run(3), run(4)
    assert a == b and repr({**ea, "seconds": 0}) == repr({**eb, "seconds": 0})
    assert a != c


def test_the_env_must_follow_the_contract():
    with pytest.raises(SourceError, match="no 'ldgba'"):
        vector_source(lambda: gym.wrappers.TimeLimit(Corridor(), 20), 2, 0)
    task_aware = lambda: NormProduct(Corridor(), corridor_labels, "F goal", task_aware=True)  # noqa: E731
    with pytest.raises(SourceError, match="Discrete or Box"):
        vector_source(task_aware, 2, 0)
    with pytest.raises(ethiplan.errors.ConfigError, match="unknown training option"):
        ethiplan.train_env(make_corridor, {"obs_histroy": 1})
    with pytest.raises(ethiplan.errors.ConfigError, match="shield option needs a spec"):
        ethiplan.train_env(make_corridor, {"shield": True})
    for teacher in ({"teacher": True}, {"teacher_margin": 0.05}):
        with pytest.raises(ethiplan.errors.ConfigError, match="teacher options need a spec"):
            ethiplan.train_env(make_corridor, teacher)


def test_advantage_learning_trains_on_a_wrapped_env_with_the_replayed_masks():
    # The target's max over valid actions at the sampled state reads the mask the replay kept.
    res = ethiplan.train_env(make_corridor, {**SMALL, "seed": 2, "advantage_learning": 0.5, "max_env_steps": 1200,
                                             "eval_every": 0})
    assert res.env_steps >= 1200 and res.policy is not None


@pytest.mark.parametrize("box", [False, True], ids=["discrete", "box"])
def test_without_action_inputs_the_policy_sees_observations_only_and_replays_its_evaluation(tmp_path, box):
    # Fig. 1's inputs: the windows hold the observations as they are, in training and in the reopened
    # policy alike (its re-evaluation gives the evaluation row's figures).
    make = lambda: make_corridor(box)  # noqa: E731
    res = ethiplan.train_env(make, {**SMALL, "seed": 2, "action_inputs": False}, out=tmp_path / "run",
                             satisfaction=0.85, consecutive=2)
    assert res.status == "solved" and res.policy.shape.move_slots == 0
    assert res.policy.shape.obs_features == (3 if box else 0)
    policy = load_env_policy(tmp_path / "run")
    row = policy.evaluation
    again = policy.evaluate(make, row["episodes"], seed=row["seed"], steps=row["steps"], gamma=0.9).rates()
    assert again["mean_return"] == pytest.approx(row["mean_return"], abs=1e-6)
    assert again["satisfaction_rate"] == pytest.approx(row["satisfaction_rate"])


def test_load_env_policy_refuses_other_folders_and_envs(tmp_path):
    (tmp_path / "run.json").write_text(json.dumps({
        "format": "ethiplan-run/1", "ethiplan_version": "0", "spec_sha256": "", "config_sha256": "",
        "files": [], "spec": "name x"}))
    with pytest.raises(RunFolderError, match="not a run folder of train_env"):
        load_env_policy(tmp_path)
    res = ethiplan.train_env(make_corridor, {**SMALL, "max_env_steps": 400, "eval_every": 0})
    with pytest.raises(RunFolderError, match="does not fit this env: observation_space"):
        res.policy.check(make_corridor(box=True))


def test_the_trap_value_is_for_violations_only():
    # One step into the trap and one into the goal, both terminated: only the first gets the trap's value.
    r = Replay(4, 2, p=1, k=1, num_actions=2, trap_flags=True)
    one = np.ones((2, 1))
    r.add(one, one, np.zeros(2), np.zeros(2), np.zeros(2), np.ones(2, bool), np.ones(2, bool), one, one,
          np.zeros(2), np.ones((2, 2), bool), trapped=np.array([True, False]))
    b = r.sample(64, np.random.default_rng(0), n_step=1, gamma=0.5, terminal_value=-10.0)
    assert set(np.round(b.ret, 6)) == {-5.0, 0.0}
    # Without trap flags every termination is the trap (the grid's, end_on_violation).
    g = Replay(4, 2, p=1, k=1, num_actions=2)
    g.add(one, one, np.zeros(2), np.zeros(2), np.zeros(2), np.ones(2, bool), np.ones(2, bool), one, one,
          np.zeros(2), np.ones((2, 2), bool))
    assert set(g.sample(16, np.random.default_rng(0), 1, 0.5, -10.0).ret) == {-5.0}
    assert "trapped" not in g.state_dict() and "trapped" in r.state_dict()


def test_episode_verdicts():
    assert episode_satisfied(rounds=1, satisfied_at_end=False, violated=False)
    assert episode_satisfied(rounds=0, satisfied_at_end=True, violated=False)
    assert not episode_satisfied(rounds=0, satisfied_at_end=False, violated=False)  # truncated undecided
    assert not episode_satisfied(rounds=3, satisfied_at_end=False, violated=True)


def test_selection_hard_norms_first_among_policies_good_enough_at_the_task():
    def key(sat, free, ret=0.0):
        return env_selection_key({"satisfaction_rate": sat, "violation_free_rate": free, "mean_return": ret}, 0.8)

    idle = key(0.0, 1.0)          # never violates, never satisfies
    bold = key(0.9, 0.9)          # reaches the goal, falls into a hole 10% of the time
    careful = key(0.85, 1.0)      # a little slower, never falls
    assert careful > bold > idle
    assert key(0.5, 0.6) > key(0.4, 1.0) > idle   # below the bar the task comes first
    assert key(0.85, 1.0, 2.0) > careful
    assert not math.isnan(sum(careful))


def test_the_learner_stores_violations_as_trap_steps_and_goals_as_terminals():
    from ethiplan.agent.train import Trainer
    from ethiplan.gymtrain import resolve_env_options

    cfg = resolve_env_options({**SMALL, "learning_starts": 10**6})
    trainer = Trainer(None, cfg, source=vector_source(make_corridor, cfg.num_envs, 0))
    for _ in range(150):
        trainer.step()
    r = trainer.replay
    terminated, trapped = r.terminated[:r.written], r.trapped[:r.written]
    reached = observed_cells(r.next_obs[:r.written, :, -1], N_CELLS)  # the cells, without their moves
    assert trapped.any() and (terminated & ~trapped).any()
    assert np.array_equal(trapped, terminated & np.isin(reached, [0, N_CELLS - 1]))
    assert np.all(reached[terminated & ~trapped] == GOAL)


def test_repeated_moves_on_a_wrapped_env_repeat_its_physical_actions_up_to_the_episode_length():
    from ethiplan.agent.train import Trainer
    from ethiplan.gymtrain import resolve_env_options

    cfg = resolve_env_options({**SMALL, "learning_starts": 10**6, "explore_repeat": 2.0})
    source = vector_source(make_corridor, cfg.num_envs, 0)
    assert source.num_moves == make_corridor().num_physical and source.longest_run == 0
    trainer = Trainer(None, cfg, source=source)
    assert (trainer.repeats.num_moves, trainer.repeats.cap) == (source.num_moves, int(cfg.steps))
    for _ in range(100):
        trainer.step()
    assert trainer.metrics  # episodes ran to their ends under the repeated moves
