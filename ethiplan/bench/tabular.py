"""Tabular Q-learning with the learner's exploration: is a spec's failure exploration or the network?

``python -m ethiplan.bench.tabular SPEC [--init V] [--optimism C] [--decay D] [--view] [--budget N]``

The deep learner explores with random starts and a linear epsilon schedule
over 16 copies (:mod:`ethiplan.agent.train`). This runs one-step tabular
Q-learning (learning rate 0.3) on the same batched product env with the same
exploration, so a spec the table learns and the network does not fails on
function approximation, and one neither learns fails on exploration. The
table is indexed by the fully observable product state (cell, automaton
state, frontier), or with ``--view`` by what the task-unaware agent sees
(its last, noisy, observation and its last k label sets).

``--init`` is the table's initial value: 0 is optimistic under a step cost
(idling earns ``step / (1 - gamma)``), ``step / (1 - gamma)`` is the value
the network's generalisation settles into. ``--optimism C --decay D`` adds
``C * D**n`` to an action taken ``n`` times in a state, when acting and in
the bootstrap of the targets. It prints the rounds of the task each
training episode completed, averaged per 50,000 env steps.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace

import numpy as np

from ethiplan.spec.options import DEFAULTS

LEARNING_RATE = 0.3
BUCKET = 50_000


@dataclass(frozen=True)
class TabularRun:
    """Rounds per finished training episode, by env-step bucket."""

    buckets: tuple[int, ...]
    """the first env step of each bucket"""
    rounds: tuple[float, ...]
    """the mean rounds per episode that ended in the bucket"""
    episodes: tuple[int, ...]


def tabular_rounds(spec, *, budget: int = 300_000, init: float = 0.0, optimism: float = 0.0,
                   decay: float = 0.7, view: bool = False, label_window: int = 3, seed: int = 1,
                   num_envs: int = 16, epsilon_decay_steps: int = DEFAULTS.epsilon_decay_steps) -> TabularRun:
    """Train a Q-table on ``spec``'s product env for ``budget`` env steps (module docstring)."""
    from ethiplan.envs.batched import BatchedProductEnv, step_end

    training = spec.training or {}
    gamma = float(training.get("gamma", DEFAULTS.gamma))
    steps = int(training.get("steps", DEFAULTS.steps))
    env = BatchedProductEnv(spec, num_envs=num_envs, seed=seed, random_start=True, steps=steps)
    nF = env.product.num_frontiers
    A = env.num_actions
    N = num_envs
    table: dict[tuple, np.ndarray] = {}
    tried: dict[tuple, np.ndarray] = {}
    windows: list[tuple[int, ...]] = [()] * N

    def row(store, key, value):
        out = store.get(key)
        if out is None:
            out = store[key] = np.full(A, value, dtype=float)
        return out

    def state(i, observed, info):
        if view:
            return int(observed), windows[i]
        return int(info["cell"][i]), int(info["q"][i]) * nF + int(info["frontier"][i])

    def optimistic(key):
        return row(table, key, init) + optimism * decay ** row(tried, key, 0.0)

    schedule = replace(DEFAULTS, epsilon_decay_steps=max(1, int(epsilon_decay_steps)))  # the learner's epsilon
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    keys = [state(i, obs["observed"][i], info) for i in range(N)]
    rounds = np.zeros(N)
    finished: list[tuple[int, float]] = []
    t = 0
    while t < budget:
        eps = schedule.epsilon_at(t)
        mask = info["action_mask"]
        actions = np.empty(N, dtype=np.int64)
        for i in range(N):
            if rng.random() < eps:
                actions[i] = rng.choice(np.flatnonzero(mask[i]))
            else:
                actions[i] = int(np.argmax(np.where(mask[i], optimistic(keys[i]), -np.inf)))
        obs, reward, terminated, truncated, info = env.step(actions)
        last, end = step_end(obs, info)  # where an episode ended, its last state
        for i in range(N):
            label = int(last["label"][i])
            if label and not (windows[i] and windows[i][-1] == label):
                windows[i] = (windows[i] + (label,))[-label_window:]
            nxt = state(i, last["observed"][i], end)
            boot = 0.0
            if not terminated[i]:
                boot = gamma * float(np.max(np.where(end["action_mask"][i], optimistic(nxt), -np.inf)))
            row(tried, keys[i], 0.0)[actions[i]] += 1
            q = row(table, keys[i], init)
            q[actions[i]] += LEARNING_RATE * (float(reward[i]) + boot - q[actions[i]])
        rounds += end["round"]
        done = terminated | truncated
        for i in np.flatnonzero(done):
            finished.append((t, float(rounds[i])))
            rounds[i] = 0
            windows[i] = ()
        keys = [state(i, obs["observed"][i], info) for i in range(N)]
        t += N
    starts, means, counts = [], [], []
    for lo in range(0, budget, BUCKET):
        these = [r for s, r in finished if lo <= s < lo + BUCKET]
        if these:
            starts.append(lo)
            means.append(float(np.mean(these)))
            counts.append(len(these))
    return TabularRun(tuple(starts), tuple(means), tuple(counts))


def main(argv: list[str] | None = None) -> int:
    from ethiplan.spec import load_spec

    parser = argparse.ArgumentParser(prog="python -m ethiplan.bench.tabular", description=__doc__.split("\n\n")[0])
    parser.add_argument("spec")
    parser.add_argument("--init", type=float, default=0.0, help="initial table value (default 0)")
    parser.add_argument("--optimism", type=float, default=0.0, help="C of C * decay**n (default 0: none)")
    parser.add_argument("--decay", type=float, default=0.7, help="decay of the optimism per try (default 0.7)")
    parser.add_argument("--view", action="store_true", help="index by the agent's view, not the product state")
    parser.add_argument("--budget", type=int, default=300_000, help="env steps (default 300,000)")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    run = tabular_rounds(load_spec(args.spec), budget=args.budget, init=args.init, optimism=args.optimism,
                         decay=args.decay, view=args.view, seed=args.seed)
    for lo, r, n in zip(run.buckets, run.rounds, run.episodes):
        print(f"{lo // 1000:>5}k-: {n:4d} episodes, {r:6.2f} rounds per episode")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
