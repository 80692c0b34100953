"""Side by side: ethiplan's learner, Algorithm 1 as written, and what a user would pick instead.

``python -m ethiplan.bench peers`` (the issue's full budget) or
``python -m ethiplan.bench.peers [--specs ...] [--seeds ...] [--steps N] [--seconds S] [--log FILE] [--write]``.

Five contenders, each trained on the product env of a spec (its noisy
observations, its motion, its training episodes) and judged by one judge:

* ``ethiplan``: the default learner (:func:`ethiplan.pipeline.train_spec`);
* ``algorithm1``: the same learner with every departure of ``docs/training.md``'s
  table undone (:data:`ALGORITHM1`): one env, a gradient step per env step on
  batches of 32, 1-step targets, no Double DQN, MSE loss, no clipping, no
  warm-up, epsilon over half the budget, a violation's target 0, no exploration
  bonus, no self-imitation, observations without the moves, greedy steps
  between the random ones;
* ``dqn``: Stable-Baselines3 ``DQN`` (``MlpPolicy``) on stacked inputs
  (:class:`WindowObservation`: the last p observed cells one-hot, the last k
  label sets multi-hot, and the action mask);
* ``qrdqn``: sb3-contrib ``QRDQN`` on the same inputs;
* ``recurrent-ppo``: sb3-contrib ``RecurrentPPO`` (``MlpLstmPolicy``) on the
  single-step observation (:class:`StepObservation`: the observed cell
  one-hot, the current label set multi-hot, the action mask).

:data:`WITH_MOVES` names the same peers with their own moves in the input
too, as ethiplan's default agent has them (``action_inputs``): each window
entry's move one-hot beside its cell, RecurrentPPO's step input with the move
that led to the observation. They are not the default because they did worse:
DQN with the moves reached the criterion on neither of the two specs tried,
without them on both (``docs/bench-peers.md``).

The peers run with their libraries' defaults except :data:`PEER_SETTINGS`
(the spec's discount, one torch thread, and the few documented changes).
SB3's algorithms know no action masks: an invalid action (an epsilon-jump the
automaton state lacks) is replaced by the first physical move
(:data:`FALLBACK_ACTION`), in training and in evaluation alike, and the mask is
part of the input, so the network can learn that both are the same.

The judge is training's early stop (:class:`~ethiplan.eval.callback.EvalCallback`):
every ``eval_every`` env steps the greedy (deterministic) policy runs
``eval_episodes`` episodes from the spec's start, the first p steps random,
with the noise seed ``seed * 7919 + k + 1`` of the k-th evaluation; a run is
solved at the first evaluation where at least ``eval_success`` of them follow
the optimal cycle of ``ethiplan check``. Seconds count from the start of
training (after the model is built) to the end of that evaluation, the
evaluations included, for every contender.

Each run goes in a fresh process (:func:`run_isolated`), so that its peak
resident memory is its own and the imports of one do not slow another.
stable-baselines3 and sb3-contrib (``pip install ethiplan[peers]``) are
imported only here, inside the functions that need them.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ethiplan.agent.history import move_slots

SCENARIOS = ("scenario1", "scenario2-strong", "scenario2-weak", "scenario3")
SUITE = ("suite:0:0", "suite:0:1")
CONTENDERS = ("ethiplan", "algorithm1", "dqn", "qrdqn", "recurrent-ppo")
WITH_MOVES = {f"{peer}-moves": peer for peer in ("dqn", "qrdqn", "recurrent-ppo")}
"""The peers with their own moves in the input too: asked for by name (``--contenders dqn-moves``), never run
by default (see the module docstring)."""
NAMED = CONTENDERS + tuple(WITH_MOVES)
"""Every contender a run can name."""
SPECS = Path(__file__).resolve().parents[2] / "specs"

ALGORITHM1 = {
    "num_envs": 1, "updates_per_step": 1.0, "batch": 32, "n_step": 1, "double_dqn": False, "huber": False,
    "grad_clip": 0.0, "learning_starts": 0, "epsilon_decay_steps": 0, "absorbing_trap": False,
    "explore_bonus": 0.0, "explore_until_clean": False, "self_imitation": 0.0, "action_inputs": False,
    "explore_temperature": 0.0,
}
"""The options that undo each departure of ``docs/training.md``'s table (the budget and judge stay the harness')."""

HARNESS_OPTIONS = ("max_env_steps", "early_stop", "random_start")
"""Options of that table's last column that the harness sets for every contender (with the ``eval_*``
options): the budget, the judge and the starts are the same for all, so :data:`ALGORITHM1` leaves them."""

FALLBACK_ACTION = 0
"""What an invalid action becomes for the peers (the first physical move, valid in every state)."""

PEER_SETTINGS = {
    "dqn": {"policy": "MlpPolicy"},
    # QRDQN's default exploration_fraction (0.005) is tuned for 10M-step Atari
    # runs: over 100,000 steps it explores for 500. DQN's default 0.1 instead.
    "qrdqn": {"policy": "MlpPolicy", "exploration_fraction": 0.1},
    "recurrent-ppo": {"policy": "MlpLstmPolicy"},
}
"""Keyword arguments of each peer beyond the library defaults; every peer also gets the spec's ``gamma``,
``seed``, ``device="cpu"`` and (DQN, QRDQN) ``buffer_size`` = the step budget (the default 1M
never fills within it, so this only saves memory)."""


@dataclass(frozen=True)
class Budget:
    """The limits of one run: env steps, CPU seconds of training, env steps between evaluations.

    The time limit is the process's CPU time (``time.process_time``), not the
    wall clock: on a shared machine a run's wall time depends on its
    neighbours, its CPU time much less, so each contender gets the same compute
    however loaded the machine is and however many runs share it.
    """

    steps: int = 300_000
    cpu_seconds: float = 600.0
    eval_every: int = 5_000


# -- inputs of the peers ----------------------------------------------------------


def label_bits(codes: np.ndarray, num_labels: int) -> np.ndarray:
    """Label codes ``(...)`` as multi-hot ``(..., L)`` uint8 (bit i = ``spec.label_names[i]``; 0 is empty)."""
    return ((np.asarray(codes)[..., None] >> np.arange(num_labels)) & 1).astype(np.uint8)


def _one_hot(index: np.ndarray, width: int) -> np.ndarray:
    """``(..., width)`` uint8 with a 1 at each ``index``."""
    out = np.zeros((*np.shape(index), width), dtype=np.uint8)
    np.put_along_axis(out, np.asarray(index, dtype=np.int64)[..., None], 1, axis=-1)
    return out


def window_features(obs_win: np.ndarray, lab_win: np.ndarray, mask: np.ndarray, num_cells: int,
                    num_labels: int, move_slots: int = 0) -> np.ndarray:
    """The stacked input ``(N, p(n+1) + p m + kL + A)`` uint8: the cells one-hot, their moves one-hot, the
    label sets multi-hot, then the mask.

    With ``move_slots`` m (``num_actions + 1``) the window's entries carry the move that led to each
    (:func:`~ethiplan.agent.history.with_moves`; slot 0: none); without, there is no move block.
    """
    n = obs_win.shape[0]
    entries = np.asarray(obs_win, dtype=np.int64)
    parts = [_one_hot(entries % (num_cells + 1), num_cells + 1).reshape(n, -1)]
    if move_slots:
        parts.append(_one_hot(entries // (num_cells + 1), move_slots).reshape(n, -1))
    return np.concatenate([*parts, label_bits(lab_win, num_labels).reshape(n, -1),
                           np.asarray(mask, dtype=np.uint8)], axis=1)


def step_features(observed: np.ndarray, label: np.ndarray, mask: np.ndarray, num_cells: int,
                  num_labels: int, move: np.ndarray | None = None, move_slots: int = 0) -> np.ndarray:
    """The single-step input ``(N, n + m + L + A)`` uint8: the observed cell one-hot, the move that led to it
    one-hot (``move``: slot 0 none, ``a + 1`` after action a; only with ``move_slots`` m), its label set,
    the mask."""
    observed = np.asarray(observed, dtype=np.int64)
    parts = [_one_hot(observed, num_cells)]
    if move_slots:
        parts.append(_one_hot(np.zeros_like(observed) if move is None else move, move_slots))
    return np.concatenate([*parts, label_bits(label, num_labels), np.asarray(mask, dtype=np.uint8)], axis=1)


def valid_or_fallback(actions, mask: np.ndarray) -> np.ndarray:
    """``actions`` with each invalid one (under the bool ``mask`` ``(N, A)``) replaced by :data:`FALLBACK_ACTION`."""
    a = np.asarray(actions, dtype=np.int64).reshape(-1)
    ok = np.asarray(mask, dtype=bool)[np.arange(a.shape[0]), a]
    return np.where(ok, a, FALLBACK_ACTION)


def _sizes(product) -> tuple[int, int]:
    g = product.pomdp
    return int(g.num_states), int(g.num_label_codes).bit_length() - 1


def _wrappers():
    """The two observation wrappers (gymnasium is imported here, not at module import)."""
    import gymnasium as gym
    from gymnasium import spaces

    from ethiplan.agent.history import Histories

    class WindowObservation(gym.Wrapper):
        """The product env with stacked inputs (:func:`window_features`) and invalid actions replaced."""

        def __init__(self, env, obs_history: int, label_history: int, moves: bool = False) -> None:
            super().__init__(env)
            self.num_cells, self.num_labels = _sizes(env.unwrapped.product)
            self.move_slots = move_slots(env.action_space.n, moves)
            self.hist = Histories(1, obs_history, label_history, self.num_cells, moves=moves)
            size = (obs_history * (self.num_cells + 1 + self.move_slots) + label_history * self.num_labels
                    + env.action_space.n)
            self.observation_space = spaces.Box(0, 1, (size,), dtype=np.uint8)
            self._mask = None

        def _features(self):
            return window_features(self.hist.obs, self.hist.labels, self._mask[None], self.num_cells,
                                   self.num_labels, self.move_slots)[0]

        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            self.hist.reset(np.array([obs["observed"]]))
            self._mask = info["action_mask"]
            return self._features(), info

        def step(self, action):
            a = int(valid_or_fallback([action], self._mask[None])[0])
            obs, reward, terminated, truncated, info = self.env.step(a)
            self.hist.obs, self.hist.labels = self.hist.advance(
                np.array([obs["observed"]]), np.array([obs["label"]]), np.array([info["epsilon"]]),
                np.array([a]) if self.move_slots else None)
            self._mask = info["action_mask"]
            return self._features(), reward, terminated, truncated, info

    class StepObservation(gym.Wrapper):
        """The product env with the single-step input (:func:`step_features`) and invalid actions replaced."""

        def __init__(self, env, moves: bool = False) -> None:
            super().__init__(env)
            self.num_cells, self.num_labels = _sizes(env.unwrapped.product)
            self.move_slots = move_slots(env.action_space.n, moves)
            size = self.num_cells + self.move_slots + self.num_labels + env.action_space.n
            self.observation_space = spaces.Box(0, 1, (size,), dtype=np.uint8)
            self._mask = None

        def _features(self, obs, move: int):
            return step_features(np.array([obs["observed"]]), np.array([obs["label"]]), self._mask[None],
                                 self.num_cells, self.num_labels, np.array([move]), self.move_slots)[0]

        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            self._mask = info["action_mask"]
            return self._features(obs, 0), info

        def step(self, action):
            a = int(valid_or_fallback([action], self._mask[None])[0])
            obs, reward, terminated, truncated, info = self.env.step(a)
            self._mask = info["action_mask"]
            return self._features(obs, a + 1), reward, terminated, truncated, info

    return WindowObservation, StepObservation


# -- the peers as policies of the rollout loop ------------------------------------


def window_policy(model, obs_history: int, label_history: int, product, moves: bool = False):
    """A feed-forward SB3 model (DQN, QRDQN) on stacked inputs as a greedy rollout policy.

    The windows are :class:`~ethiplan.agent.policy.HistoryPolicy`'s, advanced as
    ethiplan's own greedy policy advances them and as :class:`WindowObservation`
    does in training; the model sees :func:`window_features` of them.
    """
    from ethiplan.agent.policy import HistoryPolicy

    num_cells, num_labels = _sizes(product)
    num_actions = int(product.num_actions)
    slots = move_slots(num_actions, moves)

    def choose(obs_win, lab_win, z, mask):
        actions, _ = model.predict(window_features(obs_win, lab_win, mask, num_cells, num_labels, slots),
                                   deterministic=True)
        return valid_or_fallback(actions, mask)

    return HistoryPolicy(choose, obs_history=obs_history, label_history=label_history, num_cells=num_cells,
                         num_frontiers=product.num_frontiers, moves=moves, num_actions=num_actions)


class RecurrentPolicy:
    """An sb3-contrib ``RecurrentPPO`` model as a rollout policy (deterministic).

    Its LSTM reads every observation once, in order, the random first steps
    included (as in training): each observation is fed when it arrives
    (:meth:`reset`, :meth:`observe`) and the action it gives is the next one.
    """

    def __init__(self, model, product, moves: bool = False) -> None:
        self.model = model
        self.num_cells, self.num_labels = _sizes(product)
        self.move_slots = move_slots(product.num_actions, moves)
        self.state = None
        self.starts = None
        self.next = None

    def _feed(self, obs: dict, info: dict, move: np.ndarray) -> None:
        mask = info["action_mask"]
        x = step_features(obs["observed"], obs["label"], mask, self.num_cells, self.num_labels, move,
                          self.move_slots)
        actions, self.state = self.model.predict(x, state=self.state, episode_start=self.starts,
                                                 deterministic=True)
        self.next = valid_or_fallback(actions, mask)
        self.starts = np.zeros_like(self.starts)

    def reset(self, obs: dict, info: dict) -> None:
        self.state = None
        self.starts = np.ones(np.asarray(obs["observed"]).shape[0], dtype=bool)
        self._feed(obs, info, np.zeros(self.starts.shape[0], dtype=np.int64))

    def act(self, obs: dict, info: dict) -> np.ndarray:
        return self.next

    def observe(self, actions, obs: dict, info: dict, terminated, truncated) -> None:
        self.starts = np.asarray(terminated) | np.asarray(truncated)
        # A new episode's first observation (the env resets in the same step) has no move before it.
        self._feed(obs, info, np.where(self.starts, 0, np.asarray(actions, dtype=np.int64) + 1))


# -- the judge --------------------------------------------------------------------


class Judge:
    """Training's early-stop criterion for any policy: the criteria, steps and seeds of
    :class:`~ethiplan.eval.callback.EvalCallback` for ``options``."""

    def __init__(self, spec, product, reference, options) -> None:
        from ethiplan.eval.callback import EvalCallback

        self.spec, self.product, self.reference, self.cfg = spec, product, reference, options
        self.callback = EvalCallback(spec, product, reference, options)

    def rates(self, policy, evaluation: int) -> dict:
        """The rates of the ``evaluation``-th (0-based) evaluation of ``policy``."""
        from ethiplan.envs.rollout import rollout_spec
        from ethiplan.eval.episodes import assess

        cb = self.callback
        ro = rollout_spec(self.spec, self.product, policy, episodes=int(self.cfg.eval_episodes), steps=cb.steps,
                          random_steps=cb.random_steps, seed=cb.seed_of(evaluation))
        return assess(self.spec, self.product, ro, self.reference, cb.criteria, gamma=float(self.cfg.gamma)
                      ).summary.rates()

    def solved(self, rates: dict) -> bool:
        return rates["success_rate"] >= float(self.cfg.eval_success)


# -- one run ----------------------------------------------------------------------


def load(spec_id: str):
    """``(spec, product, reference)`` of ``specs/<id>.eth``, a ``.eth`` path, or ``suite:SEED:INDEX``."""
    from ethiplan.compile import compile_spec
    from ethiplan.pipeline import optimum_reference
    from ethiplan.spec import load_spec, parse_spec

    if spec_id.startswith("suite:"):
        from ethiplan.bench.suite import generate

        _, seed, index = spec_id.split(":")
        drawn = generate(int(seed), int(index) + 1)[int(index)]
        spec = parse_spec(drawn.text, f"{drawn.name}.eth")
    else:
        path = Path(spec_id) if spec_id.endswith(".eth") else SPECS / f"{spec_id}.eth"
        spec = load_spec(path)
    compiled = compile_spec(spec)
    return compiled.spec, compiled.product, optimum_reference(compiled)


def _options(spec, contender: str, seed: int, budget: Budget):
    from ethiplan.spec.options import resolve

    # eval_confirm and eval_audit 0: every contender is judged by the one short criterion of the Judge
    # and stops at it; eval_average 0: one policy per evaluation, as the peers get (two on the same
    # episodes would be two tries).
    overrides = {"seed": seed, "device": "cpu", "max_env_steps": budget.steps, "time_limit": 0.0,
                 "eval_every": budget.eval_every, "checkpoint_every": 0, "eval_confirm": 0, "eval_audit": 0,
                 "eval_average": 0.0}
    if contender == "algorithm1":
        overrides.update(ALGORITHM1)
    return resolve(spec.training, None, overrides)


def run_one(spec_id: str, contender: str, seed: int, budget: Budget) -> dict:
    """Train ``contender`` on a spec once and judge it (see the module docstring); one record."""
    if contender not in NAMED:
        raise ValueError(f"unknown contender {contender!r}; one of {', '.join(NAMED)}")
    spec, product, reference = load(spec_id)
    cfg = _options(spec, contender, seed, budget)
    judge = Judge(spec, product, reference, cfg)
    if contender in ("ethiplan", "algorithm1"):
        record = _run_ethiplan(spec, product, reference, cfg, judge, budget)
        record["settings"] = dict(ALGORITHM1) if contender == "algorithm1" else {}
    else:
        record = _run_peer(contender, spec, product, cfg, judge, budget)
    record.update(spec=spec_id, contender=contender, seed=seed, budget=asdict(budget),
                  optimal_cycle=reference.cycle_length,
                  peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    record["steps_per_s"] = record["env_steps"] / record["cpu"] if record["cpu"] > 0 else 0.0
    return record


def _run_ethiplan(spec, product, reference, cfg, judge: Judge, budget: Budget) -> dict:
    from ethiplan.pipeline import train_spec

    c0 = time.process_time()
    solved_cpu = []

    def progress(p) -> None:  # called right after each evaluation: the CPU time of the solving one
        ev = p.evaluation or {}
        if p.event == "eval" and not solved_cpu and judge.solved(ev):
            solved_cpu.append(time.process_time() - c0)

    t0 = time.perf_counter()
    trained = train_spec(spec, cfg, product=product, reference=reference, progress=progress,
                         stop=lambda: time.process_time() - c0 >= budget.cpu_seconds)
    result, trainer = trained.result, trained.trainer
    solved_at = (result.solved_at_steps, result.solved_at_seconds) if result.solved_at_steps is not None else None
    last = trainer.last_eval or {}
    if solved_at is None and last.get("env_steps", -1) < trainer.env_steps:
        # The final policy, judged like the peers' final one.
        row = trained.evaluation.run_evaluation(trainer)
        if judge.solved(row):
            solved_at = (trainer.env_steps, time.perf_counter() - t0)
            solved_cpu.append(time.process_time() - c0)
    best_row = trainer.best_row or {}
    cpu = time.process_time() - c0
    return {"status": "time-limit" if result.status == "interrupted" else result.status,
            "env_steps": result.env_steps, "seconds": time.perf_counter() - t0, "cpu": cpu,
            "solved_steps": solved_at[0] if solved_at else None, "solved_seconds": solved_at[1] if solved_at else None,
            "solved_cpu": solved_cpu[0] if solved_at and solved_cpu else None,
            "best": best_row.get("success_rate")}


def _run_peer(contender: str, spec, product, cfg, judge: Judge, budget: Budget) -> dict:
    import gymnasium as gym
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    import ethiplan.envs.gym_env  # noqa: F401  (registers ethiplan/Product-v0)

    torch.set_num_threads(int(cfg.threads))
    moves = contender in WITH_MOVES
    contender = WITH_MOVES.get(contender, contender)
    WindowObservation, StepObservation = _wrappers()
    env = gym.make("ethiplan/Product-v0", spec=spec, product=product)
    from ethiplan.agent.memory import label_history_of

    p, k = int(cfg.obs_history), label_history_of(cfg, spec, product)
    settings = dict(PEER_SETTINGS[contender])
    policy_name = settings.pop("policy")
    common = {"gamma": float(cfg.gamma), "seed": int(cfg.seed), "device": "cpu", "verbose": 0}
    if contender == "recurrent-ppo":
        from sb3_contrib import RecurrentPPO

        model = RecurrentPPO(policy_name, StepObservation(env, moves), **common, **settings)
        make_policy = lambda: RecurrentPolicy(model, product, moves)  # noqa: E731
    else:
        if contender == "dqn":
            from stable_baselines3 import DQN as Algo
        else:
            from sb3_contrib import QRDQN as Algo
        settings.setdefault("buffer_size", int(budget.steps))
        model = Algo(policy_name, WindowObservation(env, p, k, moves), **common, **settings)
        make_policy = lambda: window_policy(model, p, k, product, moves)  # noqa: E731
    evals: list[dict] = []
    state = {"solved": None, "status": "budget", "best": None}
    t0, c0 = time.perf_counter(), time.process_time()

    def evaluate(steps: int) -> bool:
        """One judged evaluation at ``steps`` env steps; whether it met the criterion."""
        rates = judge.rates(make_policy(), len(evals))
        secs, cpu = time.perf_counter() - t0, time.process_time() - c0
        evals.append({"env_steps": steps, "seconds": round(secs, 3), "cpu": round(cpu, 3),
                      "success_rate": rates["success_rate"]})
        if state["best"] is None or rates["success_rate"] > state["best"]:
            state["best"] = rates["success_rate"]
        if judge.solved(rates):
            state["solved"] = (steps, secs, cpu)
            state["status"] = "solved"
            return True
        return False

    class JudgeCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.last = 0

        def _on_step(self) -> bool:
            if time.process_time() - c0 >= budget.cpu_seconds:
                state["status"] = "time-limit"
                return False
            if self.num_timesteps >= budget.steps:  # on-policy learners would finish their rollout past it
                return False
            if self.num_timesteps - self.last < budget.eval_every:
                return True
            self.last = self.num_timesteps
            return not evaluate(self.num_timesteps)

    model.learn(total_timesteps=int(budget.steps), callback=JudgeCallback())
    if state["solved"] is None and (not evals or evals[-1]["env_steps"] < model.num_timesteps):
        evaluate(int(model.num_timesteps))  # the final policy, as ethiplan's runs end with one
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    solved = state["solved"]
    full = {"policy": policy_name, **common, **settings, "moves": moves}  # whether the inputs carry the moves
    full.pop("seed")
    return {"status": state["status"], "env_steps": int(model.num_timesteps), "seconds": seconds, "cpu": cpu,
            "solved_steps": solved[0] if solved else None, "solved_seconds": solved[1] if solved else None,
            "solved_cpu": solved[2] if solved else None,
            "best": state["best"], "evaluations": evals, "settings": full}


def run_isolated(spec_id: str, contender: str, seed: int, budget: Budget) -> dict:
    """:func:`run_one` in a fresh Python process (its own peak memory, its own imports)."""
    cmd = [sys.executable, "-m", "ethiplan.bench.peers", "--one", spec_id, contender, str(seed),
           "--steps", str(budget.steps), "--cpu-seconds", str(budget.cpu_seconds),
           "--eval-every", str(budget.eval_every)]
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        return {"spec": spec_id, "contender": contender, "seed": seed, "budget": asdict(budget),
                "status": "error", "error": done.stderr.strip().splitlines()[-3:] or ["(no output)"],
                "env_steps": 0, "seconds": time.perf_counter() - t0, "cpu": 0.0, "solved_steps": None,
                "solved_seconds": None, "solved_cpu": None, "best": None, "steps_per_s": 0.0, "peak_mb": None}
    return json.loads(done.stdout.strip().splitlines()[-1])


# -- many runs, and the table -----------------------------------------------------


def read_log(path: Path | None) -> list[dict]:
    """The records of a JSON-lines log (none if it does not exist)."""
    if path is None or not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def benchmark(specs, seeds, contenders=CONTENDERS, budget: Budget = Budget(), *, log: Path | None = None,
              deadline: float | None = None, jobs: int = 1, isolate: bool = True, report=None) -> list[dict]:
    """Every run of ``seeds x specs x contenders``, started in that order (seeds outermost, so a cut
    benchmark still covers every spec), ``jobs`` at a time.

    Runs already in ``log`` (a JSON-lines file; each new record is appended) are
    not repeated. With ``deadline`` (a ``time.time()``), a run that would
    likely not end before it (the longest wall time of a run so far, at first
    five times the CPU budget) is not started.
    """
    import threading
    from concurrent.futures import ThreadPoolExecutor

    records = read_log(log)
    done = {(r["spec"], r["contender"], r["seed"]) for r in records}
    todo = [(spec_id, contender, seed) for seed in seeds for spec_id in specs for contender in contenders
            if (spec_id, contender, seed) not in done]
    lock = threading.Lock()
    longest = [5.0 * budget.cpu_seconds]

    def one(job):
        if deadline is not None and time.time() + longest[0] > deadline:
            return None
        t0 = time.perf_counter()
        record = (run_isolated if isolate else run_one)(*job, budget)
        with lock:
            longest[0] = max(longest[0], time.perf_counter() - t0)
            records.append(record)
            if log is not None:
                with log.open("a") as f:
                    f.write(json.dumps(record) + "\n")
            if report is not None:
                report(record)
        return record

    if jobs <= 1:
        for job in todo:
            one(job)
    else:
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            list(pool.map(one, todo))
    return records


def _median(values) -> float:
    inf = float("inf")
    return statistics.median(v if v is not None else inf for v in values)


def _fmt(x: float, spec: str) -> str:
    return "-" if x == float("inf") else format(x, spec)


def render(records: list[dict], budget: Budget, *, note: str = "") -> str:
    """The Markdown page: per spec and contender, solved k/n, medians, rates, memory; the settings."""
    inf = float("inf")
    specs = list(dict.fromkeys(r["spec"] for r in records))
    lines = ["# Side by side: ethiplan, Algorithm 1 as written, Stable-Baselines3 and sb3-contrib", ""]
    if note:
        lines += [note, ""]
    lines += [
        f"Budget per run: {budget.steps:,} env steps or {budget.cpu_seconds:g} s of CPU time, whichever comes "
        f"first; a greedy evaluation every {budget.eval_every:,} env steps (ethiplan's `eval_every`), judged by "
        "training's early stop (>= 95% of 20 episodes from the spec's start follow the optimal cycle of "
        "`ethiplan check`, the first p steps random; the same noise seeds for every contender). Times are "
        "CPU seconds of the run's process from the start of training to the end of the evaluation that met "
        "the criterion, evaluations included (wall seconds in the per-seed column). Medians count an unsolved "
        "run as infinite; \"x ethiplan\" is the contender's median CPU seconds to the criterion over "
        "ethiplan's (for an unsolved median: at least its CPU seconds run over ethiplan's). env steps/s: per "
        "CPU second, evaluations included. Peak memory: the peak resident set of the run's own process "
        "(Python, numpy and torch take about 300 MB of it).",
        "",
        "| spec | contender | solved | env steps to criterion (median) | CPU s to criterion (median) | "
        "best success (median) | env steps/CPU s | x ethiplan | peak MB | per seed |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    wins = []
    for spec_id in specs:
        rows = [r for r in records if r["spec"] == spec_id]
        base = [r for r in rows if r["contender"] == "ethiplan"]
        base_cpu = _median(r.get("solved_cpu") for r in base) if base else inf
        base_solved = sum(r["solved_steps"] is not None for r in base)
        for contender in NAMED:
            rs = [r for r in rows if r["contender"] == contender]
            if not rs:
                continue
            solved = sum(r["solved_steps"] is not None for r in rs)
            med_steps = _median(r["solved_steps"] for r in rs)
            med_cpu = _median(r.get("solved_cpu") for r in rs)
            best = statistics.median(r["best"] if r["best"] is not None else 0.0 for r in rs)
            rate = statistics.median(r["steps_per_s"] for r in rs)
            mems = [r["peak_mb"] for r in rs if r.get("peak_mb") is not None]
            if contender == "ethiplan" or base_cpu == inf:
                ratio = "-"
            elif med_cpu != inf:
                ratio = f"{med_cpu / base_cpu:.1f}"
            else:
                ratio = f"> {statistics.median(r['cpu'] for r in rs) / base_cpu:.1f}"
            per = "; ".join(_per_seed(r) for r in sorted(rs, key=lambda r: r["seed"]))
            lines.append(
                f"| {spec_id} | {contender} | {solved}/{len(rs)} | {_fmt(med_steps, ',.0f')} | "
                f"{_fmt(med_cpu, '.1f')} | {best:.0%} | {rate:,.0f} | {ratio} | "
                f"{f'{max(mems):,.0f}' if mems else '-'} | {per} |")
            if contender != "ethiplan" and base and (solved > base_solved or (solved and med_cpu < base_cpu)):
                wins.append(f"{contender} on {spec_id}")
    lines += ["", "Where a contender beats ethiplan's default here (more runs solved, or a shorter median "
              "time to the criterion): " + (", ".join(wins) if wins else "nowhere") + ".", ""]
    lines += ["## Settings", "",
              "* `ethiplan`: the default options of `docs/training.md` (16 env copies, 5-step Double DQN, "
              "Huber loss, ...), with the budget above and no confirmation on full-length episodes "
              "(`eval_confirm: 0`, `eval_audit: 0`: every contender meets the one criterion of the judge and "
              "stops there).",
              "* `algorithm1`: the same learner with " + ", ".join(f"`{k}: {v}`" for k, v in ALGORITHM1.items())
              + " (every departure of `docs/training.md`'s table undone, except the budget, the judge and the "
              "starts).",
              ]
    seen = {}
    for r in records:
        peer = WITH_MOVES.get(r["contender"], r["contender"])
        if peer in PEER_SETTINGS and r.get("settings") and r["contender"] not in seen:
            seen[r["contender"]] = r["settings"]
    inputs = {"dqn": "input: the last p observed cells one-hot (with a padding symbol){moves}, the last k "
                     "non-empty label sets multi-hot, the action mask (uint8)",
              "qrdqn": "input: dqn's{moves}",
              "recurrent-ppo": "input: the observed cell one-hot{moves}, the current label set multi-hot, the "
                               "action mask"}
    for contender in [*PEER_SETTINGS, *WITH_MOVES]:
        if contender in seen:
            kwargs = {k: v for k, v in seen[contender].items() if k != "moves"}
            # Records made before the moves were an input choice lack the entry: they had none.
            moves = ", each with the move that led to it one-hot" if seen[contender].get("moves") else ""
            lines.append(f"* `{contender}`: the library's defaults except "
                         + ", ".join(f"`{k}={v!r}`" for k, v in kwargs.items())
                         + f"; {inputs[WITH_MOVES.get(contender, contender)].format(moves=moves)}; an invalid "
                         "action becomes move "
                         f"{FALLBACK_ACTION}.")
    lines += ["* Every contender: one torch thread, CPU, the spec's product env (`ethiplan/Product-v0`) "
              "with its noisy observations, random starts and 800-step episodes (the spec's `training` "
              "defaults); each run in a fresh process.", "",
              "Reproduce: `python -m ethiplan.bench.peers --write` (the full budget: "
              f"{', '.join(SCENARIOS + SUITE)}; seeds 0-2; 300,000 steps or 600 CPU s), or with "
              "`--specs ... --seeds ... --steps N --cpu-seconds S --jobs J --log FILE` for a reduced one "
              "(`--render --log FILE --write` renders a log)."]
    return "\n".join(lines)


def _per_seed(r: dict) -> str:
    if r["status"] == "error":
        return f"{r['seed']}: error ({' '.join(r.get('error', []))[-120:]})"
    if r["solved_steps"] is not None:
        cpu = r.get("solved_cpu")
        return (f"{r['seed']}: {r['solved_steps']:,d} steps, {cpu:.0f} CPU s, {r['solved_seconds']:.0f} s"
                if cpu is not None else f"{r['seed']}: {r['solved_steps']:,d} steps, {r['solved_seconds']:.0f} s")
    return (f"{r['seed']}: not solved (best {r['best'] or 0:.0%}; {r['env_steps']:,d} steps, {r['cpu']:.0f} CPU s, "
            f"{r['seconds']:.0f} s, {r['status']})")


def run(quick: bool = False, log=None) -> str:
    """The page (the topic of ``python -m ethiplan.bench``); ``quick``: one spec, one seed, 5,000 steps."""
    _require_extras()
    budget = Budget(steps=5_000, cpu_seconds=60, eval_every=2_500) if quick else Budget()
    specs = SCENARIOS[:1] if quick else SCENARIOS + SUITE
    seeds = (0,) if quick else (0, 1, 2)
    return render(benchmark(specs, seeds, budget=budget, report=log), budget)


def _require_extras() -> None:
    import importlib.util

    missing = [m for m in ("stable_baselines3", "sb3_contrib") if importlib.util.find_spec(m) is None]
    if missing:
        raise ModuleNotFoundError(f"the peers benchmark needs {', '.join(missing)}: pip install 'ethiplan[peers]'",
                                  name=missing[0])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ethiplan.bench.peers", description=__doc__.split("\n\n")[0])
    parser.add_argument("--one", nargs=3, metavar=("SPEC", "CONTENDER", "SEED"),
                        help="one run in this process; prints its record as JSON")
    parser.add_argument("--specs", nargs="+", default=list(SCENARIOS + SUITE),
                        help="specs/<name>.eth names, .eth paths or suite:SEED:INDEX")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--contenders", nargs="+", default=list(CONTENDERS), choices=NAMED)
    parser.add_argument("--steps", type=int, default=Budget.steps, help="env-step budget of a run")
    parser.add_argument("--cpu-seconds", type=float, default=Budget.cpu_seconds, help="CPU-time budget of a run")
    parser.add_argument("--eval-every", type=int, default=Budget.eval_every)
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time (each in its own process)")
    parser.add_argument("--log", type=Path, help="JSON-lines file of the records (runs in it are not repeated)")
    parser.add_argument("--deadline", type=float, help="a Unix time: start no run that would likely end after it")
    parser.add_argument("--write", type=Path, nargs="?", const=SPECS.parent / "docs" / "bench-peers.md",
                        help="write the page (default docs/bench-peers.md)")
    parser.add_argument("--note", default="", help="a paragraph for the top of the page")
    parser.add_argument("--render", action="store_true", help="only render the records of --log")
    args = parser.parse_args(argv)
    try:
        _require_extras()
    except ModuleNotFoundError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.one and args.one[1] not in NAMED:
        parser.error(f"unknown contender {args.one[1]!r}; one of {', '.join(NAMED)}")
    budget = Budget(steps=args.steps, cpu_seconds=args.cpu_seconds, eval_every=args.eval_every)
    if args.one:
        spec_id, contender, seed = args.one
        print(json.dumps(run_one(spec_id, contender, int(seed), budget)))
        return 0
    if args.render:
        records = read_log(args.log)
        if records:
            budget = Budget(**records[0]["budget"])
    else:
        def report(r):
            print(json.dumps({k: r.get(k) for k in ("spec", "contender", "seed", "status", "solved_steps",
                                                    "solved_cpu", "best", "env_steps", "cpu", "seconds")}),
                  flush=True)

        records = benchmark(args.specs, args.seeds, args.contenders, budget, log=args.log,
                            deadline=args.deadline, jobs=args.jobs, report=report)
    page = render(records, budget, note=args.note)
    if args.write:
        from ethiplan.bench.__main__ import machine

        args.write.write_text(f"<!-- written by `python -m ethiplan.bench.peers --write` -->\n"
                              f"Machine: {machine()}\n\n{page}\n")
    else:
        print(page)
    return 0


if __name__ == "__main__":
    sys.exit(main())
