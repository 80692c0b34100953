"""Taxi-v4: "pick the passenger up, then drop them off", with a soft norm on the main street.

Labels come from Taxi's state decoding (``ethiplan.wrappers.taxi_labeler``):
``pickup`` (the passenger is in the taxi), ``dropoff`` (at their destination,
where Taxi ends the episode) and ``main_street``, row 2 of the map, the one
street that runs across it. The task is ``G F (pickup & F dropoff)``, the soft
norm ``main_street: -0.05`` (a penalty per step spent there) and a step cost
of -0.01. Tabular Q-learning through the wrapper, trained twice: with the soft
norm and without it, so the effect of the norm shows in the time spent on the
main street.

    python examples/taxi.py                  # 50k steps per run
    python examples/taxi.py --steps 5000     # a quick try
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np

from ethiplan.wrappers import NormProduct, taxi_decode, taxi_labeler
from tabular import act, q_learning

TASK = "G F (pickup & F dropoff)"
MAIN_STREET = [(2, col) for col in range(5)]


def make_env(soft_penalty: float = -0.05) -> NormProduct:
    """Taxi-v4 (200-step limit) with the task, the step cost and the soft norm."""
    soft = {"main_street": soft_penalty} if soft_penalty else {}
    return NormProduct(gym.make("Taxi-v4", disable_env_checker=True),
                       taxi_labeler({"main_street": MAIN_STREET}), TASK, soft=soft,
                       step_cost=-0.01)


def evaluate(env: NormProduct, Q: np.ndarray, episodes: int, seed: int) -> dict:
    """Delivery rate, mean steps and mean steps on the main street of a greedy policy."""
    n_q = env.ldgba.num_states
    delivered, steps, on_street = 0, 0, 0
    for e in range(episodes):
        obs, info = env.reset(seed=seed + e)
        while True:
            x = int(obs) * n_q + info["q"]
            obs, _r, terminated, truncated, info = env.step(act(Q, x, info["action_mask"]))
            steps += 1
            on_street += taxi_decode(obs)[0] == 2
            if terminated or truncated:
                delivered += "dropoff" in info["labels"]
                break
    return {"delivered": delivered / episodes, "steps": steps / episodes,
            "main_street_steps": on_street / episodes}


def run(steps: int, seed: int, episodes: int) -> dict:
    out = {"task": TASK, "steps": steps}
    for name, penalty in [("with_soft_norm", -0.05), ("without", 0.0)]:
        env = make_env(penalty)
        Q = q_learning(env, steps, seed=seed, gamma=0.99, alpha=0.2, q_init=0.0,
                       explore_fraction=0.3, replay=4)
        out[name] = evaluate(env, Q, episodes, seed=10_000 + seed)
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50_000, help="Q-learning steps per run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=200, help="evaluation episodes")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    res = run(args.steps, args.seed, args.episodes)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for name in ("with_soft_norm", "without"):
            r = res[name]
            print(f"{name:15s} delivered {r['delivered']:.0%}, {r['steps']:.1f} steps per "
                  f"episode, {r['main_street_steps']:.1f} of them on the main street")
    return res


if __name__ == "__main__":
    main()
