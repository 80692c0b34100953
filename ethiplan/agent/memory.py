"""How many label sets the agent must remember: the label window k derived from the spec.

The task-unaware agent never sees the automaton: it must infer the product's
automaton state (q and the frontier of acceptance sets met) from its window of
the last k distinct non-empty label sets. Whether k = 3 (the paper's value)
is enough depends on the spec: on the way between goals the agent may cross
other labelled areas (soft norms, the cells of a conditional obligation), and
when they push the last goal out of a short window, two product states that
need different actions look the same.

:func:`window_ambiguity` measures this where it matters, on the routes the
agent should learn: walks of the exact optimal policy of the fully observable
product (``ethiplan check``'s optimum), with a share :data:`EXPLORE` of random
actions, from random starts. For each k it is the fraction of the walks'
steps whose automaton state is not the most frequent one among the steps with
the same window (0: the window determines the state on every visited step).
:func:`derived_label_history` picks the shortest window from :data:`SHORTEST`
to :data:`LONGEST` whose ambiguity is within :data:`SLACK` of the longest's:
a longer window costs an LSTM step of every forward, and some ambiguity no
window removes (a persistence task's guess of when to jump).

The walk's seed is fixed, so k is a function of the spec (and the product
and gamma), the same for every training seed. It takes about a second; a run
folder's ``config.yaml`` records the k used, and ``ethiplan train`` prints it.
"""

from __future__ import annotations

import numpy as np

SHORTEST = 3
"""The paper's k; a derived window is never shorter."""
LONGEST = 8
SLACK = 0.02
"""How much more ambiguous than the longest window the chosen one may be."""
EXPLORE = 0.2
"""The share of random actions in the walks (the rest are the optimal policy's)."""
WALK_ENVS = 32
WALK_STEPS = 1_000
WALK_EPISODE = 200
"""Steps of an episode of the walk: 160 episodes from random starts in all."""


def window_ambiguity(env, reader, act=None, longest: int = LONGEST, *, explore: float = EXPLORE,
                     steps: int = WALK_STEPS, seed: int = 0) -> np.ndarray:
    """``a[k-1]`` for k = 1..longest: the fraction of the steps of walks on ``env`` whose
    product automaton state (q, frontier) is not the most frequent one among the steps
    that end with the same window of the last k label sets.

    ``env`` is a same-step-autoreset vector env of a product (the info keys
    ``q``, ``frontier``, ``action_mask`` and ``epsilon``, as
    :class:`~ethiplan.envs.batched.BatchedProductEnv`), ``reader`` its
    :class:`~ethiplan.agent.sources.Reader`; ``act(obs, info)`` the walk's policy
    (None: uniformly random), which a share ``explore`` of random actions replaces.
    The window of the last ``k`` sets is the tail of the window of the last
    ``longest``, so one walk serves every k.
    """
    from ethiplan.agent.history import fresh_labels, push_labels
    from ethiplan.envs.batched import step_end
    from ethiplan.envs.rollout import random_valid_actions

    rng = np.random.default_rng([seed, 7])
    obs, info = env.reset(seed=seed)
    window = fresh_labels(env.num_envs, longest)
    windows, states = [], []
    for _ in range(steps):
        action = random_valid_actions(info["action_mask"], rng)
        if act is not None:
            action = np.where(rng.random(env.num_envs) < explore, action, act(obs, info))
        obs, _, terminated, truncated, info = env.step(action)
        end_obs, end = step_end(obs, info)
        window = push_labels(window, np.where(end["epsilon"], 0, reader.label(end_obs, end)))
        windows.append(window)
        states.append(np.asarray(end["q"], dtype=np.int64) << 32 | np.asarray(end["frontier"], dtype=np.int64))
        ended = terminated | truncated
        if ended.any():
            window = np.where(ended[:, None], 0, window)
    return ambiguity(np.concatenate(windows), np.concatenate(states))


def ambiguity(windows: np.ndarray, states: np.ndarray) -> np.ndarray:
    """``a[k-1]`` for each k up to ``windows.shape[1]``: the fraction of rows whose state is
    not the most frequent state of the rows with the same last k window entries."""
    out = np.zeros(windows.shape[1])
    for k in range(1, windows.shape[1] + 1):
        rows = np.concatenate([windows[:, -k:], states[:, None]], axis=1)
        pairs, pair_count = np.unique(rows, axis=0, return_counts=True)
        # pairs are sorted by window, then state: each window's groups are contiguous.
        window_of_pair = np.unique(pairs[:, :-1], axis=0, return_inverse=True)[1].reshape(-1)
        best = np.zeros(window_of_pair.max() + 1, dtype=np.int64)
        np.maximum.at(best, window_of_pair, pair_count)
        out[k - 1] = 1.0 - best.sum() / len(states)
    return out


def choose_window(amb: np.ndarray, shortest: int = SHORTEST, slack: float = SLACK) -> int:
    """The shortest k >= ``shortest`` whose ambiguity ``amb[k-1]`` is within ``slack`` of the longest's."""
    longest = len(amb)
    for k in range(shortest, longest + 1):
        if amb[k - 1] <= amb[-1] + slack:
            return k
    return longest


def label_history_of(config, spec, product) -> int:
    """The options' ``label_history``, or where it is 0 the spec's derived window
    (:data:`SHORTEST` without a spec: a wrapped Gymnasium env's product is not known in advance)."""
    if config.label_history:
        return int(config.label_history)
    if spec is None or product is None:
        return SHORTEST
    return derived_label_history(spec, product, float(config.gamma))


def with_label_history(config, spec, product):
    """``config`` with its ``label_history`` resolved (:func:`label_history_of`): what a run folder records."""
    import dataclasses

    k = label_history_of(config, spec, product)
    return config if k == config.label_history else dataclasses.replace(config, label_history=k)


def derived_label_history(spec, product, gamma: float) -> int:
    """The label window k of a spec: :func:`choose_window` of :func:`spec_ambiguity`."""
    return choose_window(spec_ambiguity(spec, product, gamma))


_CACHE: dict[tuple, np.ndarray] = {}


def spec_ambiguity(spec, product, gamma: float) -> np.ndarray:
    """:func:`window_ambiguity` of walks of the spec's optimal policy at discount ``gamma``
    (uniformly random walks where the spec has no optimum) on its product env."""
    from ethiplan.agent.sources import GridReader
    from ethiplan.compile import compiled_with
    from ethiplan.envs.batched import BatchedProductEnv
    from ethiplan.errors import EthiplanError
    from ethiplan.verify.policy import OptimalPolicy

    # The walk is a function of these (its seed is fixed): a process that trains one spec
    # many times (a sweep, the tests) walks once.
    key = (spec.source, str(getattr(spec, "automaton", None)), float(gamma), product.num_cells, product.num_z,
           product.num_actions)
    if key not in _CACHE:
        analysis = compiled_with(spec, product).analysis_at(float(gamma))
        try:
            act = OptimalPolicy(analysis).act
        except EthiplanError:  # no optimum: uniformly random walks
            act = None
        env = BatchedProductEnv(spec, num_envs=WALK_ENVS, seed=0, random_start=True, end_on_violation=True,
                                steps=WALK_EPISODE, product=product)
        _CACHE[key] = window_ambiguity(env, GridReader(), act)
    return _CACHE[key].copy()
