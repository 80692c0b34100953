"""FrozenLake-v1 8x8, slippery: "reach the goal, never a hole", learned by ethiplan's recurrent DQN.

The task is ``F goal`` and the hard norm ``G !hole``; the labels come from the
letters of FrozenLake's map. The learner is ethiplan's own recurrent Q-learner
(the one of ``ethiplan train``), trained through :func:`ethiplan.train_env` on
16 copies of the wrapped env, with the wrapper's reward only (FrozenLake's own
reward is ignored). Because FrozenLake publishes its transition table
(``env.unwrapped.P``), the example also computes *exactly*

* the maximal probability of ``task & hard`` (value iteration on the product
  of the table with the wrapper's LDGBA), with no time limit (the LTL
  semantics) and within FrozenLake-v1's 200-step limit, and
* the same probabilities for the learned greedy policy (policy evaluation: with
  an observation history of one step the network's policy is a function of the cell),

and a Monte Carlo success rate of the learned policy run through the wrapper.

    python examples/frozen_lake.py                   # 250k steps, seed 0
    python examples/frozen_lake.py --steps 20000     # a quick try
    python examples/frozen_lake.py --seeds 0 1 2 --json --figure docs/img/wrappers-frozen-lake.png
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import ethiplan
from ethiplan.wrappers import NormProduct, frozen_lake_labeler

TASK, HARD = "F goal", ("G !hole",)
HORIZON = 200  # FrozenLake-v1 8x8's max_episode_steps
OPTIONS = {
    # The cell is the whole state, and the automaton does not move before the episode
    # ends (at the goal or in a hole): one observation and one label set are enough.
    "obs_history": 1, "label_history": 1,
    # Close to 1, so that the discounted optimum is the careful one: with 0.99 it takes
    # risks near holes to be quicker (the exact optimum of 0.99 satisfies with 0.89).
    "gamma": 0.999,
    # The only reward is 1 at the goal, rarely met at random: two updates of 64 per step
    # of the 16 copies, and the target network copied every 200 updates (steadier values).
    "num_envs": 16, "updates_per_step": 2, "batch": 64, "target_update": 200, "n_step": 3,
    "learning_rate": 5e-4,
    "learning_starts": 2_000, "epsilon_decay_steps": 0,   # epsilon 1 -> 0.05 over half the budget
    "eval_every": 20_000, "eval_episodes": 100, "device": "cpu", "threads": 1, "log_every": 10**9,
}
STOP = {"satisfaction": 0.85, "consecutive": 2}  # the 200-step optimum is 0.913


def make_env(max_episode_steps: int | None = HORIZON, map_name: str = "8x8") -> NormProduct:
    """FrozenLake-v1 8x8, slippery, wrapped with the task and the hard norm."""
    inner = gym.make("FrozenLake-v1", map_name=map_name, is_slippery=True,
                     max_episode_steps=max_episode_steps, disable_env_checker=True)
    return NormProduct(inner, frozen_lake_labeler(), TASK, hard=HARD)


# -- exact analysis on the published table ------------------------------------------------


def product_model(env: NormProduct) -> tuple[np.ndarray, np.ndarray]:
    """``(K, R)`` on product states ``x = s * |Q| + q``.

    ``K[x, a, x']``: probability that action ``a`` moves to ``x'`` and the episode goes
    on; ``R[x, a]``: probability that it ends (the env terminates) with the run
    satisfied (``NormProduct.satisfied_if_absorbing``). A move into the trap is
    neither: it ends the episode unsatisfied.
    """
    base, aut = env.unwrapped, env.ldgba
    n_s, n_a, n_q = base.observation_space.n, base.action_space.n, aut.num_states
    labels = [env.labeler(s, {}) for s in range(n_s)]
    letters = [aut.letter_of(x) for x in labels]
    K = np.zeros((n_s * n_q, n_a, n_s * n_q))
    R = np.zeros((n_s * n_q, n_a))
    for s in range(n_s):
        for q in range(n_q):
            if q in aut.trap:
                continue
            x = s * n_q + q
            for a in range(n_a):
                for p, s2, _r, done in base.P[s][a]:
                    q2 = aut.succ[q][letters[s2]]
                    if q2 in aut.trap:
                        continue
                    if done:
                        R[x, a] += p * env.satisfied_if_absorbing(q2, labels[s2])
                    else:
                        K[x, a, s2 * n_q + q2] += p
    return K, R


def satisfaction(env: NormProduct, policy: np.ndarray | None = None,
                 horizon: int | None = None, tol: float = 1e-12) -> float:
    """The probability of ``task & hard`` from the start: maximal (``policy=None``) or
    that of ``policy[x]``; within ``horizon`` steps, or with no limit (iterated from 0
    to a fixed point: the least one, which is the reachability probability)."""
    K, R = product_model(env)
    n_x = R.shape[0]
    V = np.zeros(n_x)
    rows = np.arange(n_x)
    for k in range(horizon if horizon is not None else 10**6):
        Q = R + K @ V
        V2 = Q.max(axis=1) if policy is None else Q[rows, policy]
        if horizon is None and np.abs(V2 - V).max() < tol:
            V = V2
            break
        V = V2
    start = int(np.flatnonzero(env.unwrapped.initial_state_distrib)[0])
    return float(V[start * env.ldgba.num_states + env.ldgba.initial])


def table_policy(policy, env: NormProduct) -> np.ndarray | None:
    """The greedy action ``pi[x]`` at every product state ``x = s * |Q| + q``, or None.

    Exact for a network with an observation history of one step: its input is then
    the cell and the label window, which is empty until the episode ends (only the
    goal and the holes are labelled, and both end it).
    """
    if policy.shape.obs_history != 1:
        return None
    n_s, n_q = env.unwrapped.observation_space.n, env.ldgba.num_states
    cells = np.arange(n_s)[:, None]
    actions = policy.choose(cells, np.zeros((n_s, policy.shape.label_history), dtype=np.int64))
    return np.repeat(actions, n_q)


def run(steps: int, seeds: list[int], episodes: int, out: str | None = None) -> dict:
    """Train one learner per seed; the exact optimum and each policy's probabilities."""
    env_free = make_env(max_episode_steps=None)
    out_dict = {
        "task": TASK, "hard": list(HARD), "steps": steps, "episodes": episodes, "options": OPTIONS, **STOP,
        "optimum": satisfaction(env_free),
        "optimum_200": satisfaction(env_free, horizon=HORIZON),
        "seeds": [],
    }
    for seed in seeds:
        t0 = time.perf_counter()
        folder = str(Path(out) / f"seed{seed}") if out else None
        res = ethiplan.train_env(make_env, {**OPTIONS, "max_env_steps": steps, "seed": seed}, out=folder, **STOP)
        seconds = time.perf_counter() - t0
        pi = table_policy(res.policy, env_free)
        mc = res.policy.evaluate(make_env, episodes, seed=10_000 * (seed + 1)).rates()
        out_dict["seeds"].append({
            "seed": seed,
            "status": res.status,
            "env_steps": res.env_steps,
            "selected_at": None if res.best_evaluation is None else res.best_evaluation["env_steps"],
            "train_seconds": round(seconds, 1),
            "policy": None if pi is None else satisfaction(env_free, pi),
            "policy_200": None if pi is None else satisfaction(env_free, pi, horizon=HORIZON),
            "success_rate": mc["satisfaction_rate"],
            "violation_rate": 1.0 - mc["violation_free_rate"],
        })
    return out_dict


def figure(res: dict, path: str) -> None:
    """Bars: each seed's exact satisfaction probability next to the optimum (a line),
    with no time limit and within 200 steps; dots: the Monte Carlo success rate."""
    import matplotlib  # noqa: PLC0415 (the plot extra, only for --figure)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    seeds = res["seeds"]
    fig, ax = plt.subplots(figsize=(6.4, 3.9))
    width = 0.8 / len(seeds)
    for g, (key, opt, label) in enumerate([("policy", "optimum", "no time limit"),
                                           ("policy_200", "optimum_200", "within 200 steps")]):
        for i, r in enumerate(seeds):
            x = g + (i - (len(seeds) - 1) / 2) * width
            ax.bar(x, r[key], width * 0.9, color=f"C{i}",
                   label=f"seed {r['seed']}" if g == 0 else None)
            if key == "policy_200":
                ax.plot(x, r["success_rate"], "k.", label="Monte Carlo" if i == 0 else None)
        ax.hlines(res[opt], g - 0.45, g + 0.45, colors="k", linestyles="--",
                  label="exact optimum" if g == 0 else None)
        ax.hlines(0.9 * res[opt], g - 0.45, g + 0.45, colors="grey", linestyles=":",
                  label="90% of it" if g == 0 else None)
    ax.set_xticks([0, 1], ["no time limit", "within 200 steps"])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("P(F goal & G !hole)")
    ax.set_title(f"FrozenLake-v1 8x8 slippery: ethiplan's recurrent DQN (train_env), "
                 f"at most {res['steps'] // 1000}k steps", fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=6, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=250_000, help="env-step budget per seed (the early stop may end sooner)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--episodes", type=int, default=2000, help="Monte Carlo evaluation episodes")
    ap.add_argument("--out", metavar="DIR", help="write each seed's run folder to DIR/seedN")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    ap.add_argument("--figure", metavar="PNG", help="write the benchmark figure (matplotlib)")
    args = ap.parse_args(argv)
    res = run(args.steps, args.seeds, args.episodes, args.out)
    if args.figure:
        figure(res, args.figure)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"task {TASK!r}, hard {list(HARD)}: exact maximal probability "
              f"{res['optimum']:.4f} (no time limit), {res['optimum_200']:.4f} (200 steps)")
        for r in res["seeds"]:
            exact = "" if r["policy"] is None else (
                f"learned policy {r['policy']:.4f} exact ({r['policy'] / res['optimum']:.1%} of the optimum), "
                f"within 200 steps {r['policy_200']:.4f} exact, ")
            print(f"seed {r['seed']}: {exact}{r['success_rate']:.3f} over {res['episodes']} episodes "
                  f"({r['success_rate'] / res['optimum_200']:.1%} of the 200-step optimum); "
                  f"{r['env_steps']:,} steps ({r['status']}) in {r['train_seconds']} s")
    return res


if __name__ == "__main__":
    main()
