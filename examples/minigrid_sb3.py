"""MiniGrid with a hard norm on lava, trained by Stable-Baselines3 through NormProduct.

``MiniGrid-LavaGapS5-v0``: cross a lava wall through its one gap to the goal.
The task is ``F goal``, the hard norm ``G !lava`` (labels from the grid cell
under the agent, ``ethiplan.wrappers.minigrid_labeler``) and a step cost of
-0.01. The observation is MiniGrid's fully observed grid as numbers
(``FullyObsWrapper`` + ``ImgObsWrapper``); the learner is sb3-contrib's
``MaskablePPO``, which reads the wrapper's ``action_masks()`` (``--algo ppo``
for plain PPO). The wrapper serves any library that speaks Gymnasium: nothing
here is ethiplan's learner.

Needs the optional extras: ``pip install "ethiplan[minigrid,peers]"``.

    python examples/minigrid_sb3.py                    # 60k steps
    python examples/minigrid_sb3.py --steps 2048       # a smoke run
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np

from ethiplan.wrappers import NormProduct, minigrid_labeler

ENV_ID = "MiniGrid-LavaGapS5-v0"
TASK, HARD = "F goal", ("G !lava",)


class FloatGrid(gym.ObservationWrapper):
    """MiniGrid's (object, colour, state) grid as float32, unnormalised: the codes are
    small integers, so SB3's image scaling by 1/255 would all but erase them."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        shape = env.observation_space.shape
        self.observation_space = gym.spaces.Box(0.0, 255.0, shape=(int(np.prod(shape)),),
                                                dtype=np.float32)

    def observation(self, obs):
        return np.asarray(obs, dtype=np.float32).ravel()


def make_env() -> NormProduct:
    """LavaGapS5, fully observed, wrapped with the task and the lava norm."""
    import minigrid  # noqa: F401, PLC0415 (registers the MiniGrid ids)
    from minigrid.wrappers import FullyObsWrapper, ImgObsWrapper  # noqa: PLC0415

    inner = FloatGrid(ImgObsWrapper(FullyObsWrapper(gym.make(ENV_ID))))
    return NormProduct(inner, minigrid_labeler(), TASK, hard=HARD, step_cost=-0.01)


def evaluate(model, episodes: int, seed: int, masked: bool) -> dict:
    """Greedy rollouts through the wrapper: satisfied (goal, no lava) and violation rates."""
    env = make_env()
    sat = viol = 0
    for e in range(episodes):
        obs, info = env.reset(seed=seed + e)
        while True:
            kw = {"action_masks": info["action_mask"]} if masked else {}
            action, _ = model.predict(obs, deterministic=True, **kw)
            obs, _r, terminated, truncated, info = env.step(int(action))
            if terminated or truncated:
                sat += bool(info["satisfied"])
                viol += bool(info["violation"])
                break
    return {"satisfied": sat / episodes, "violation": viol / episodes}


def run(steps: int, seed: int, episodes: int, algo: str = "maskable-ppo") -> dict:
    from stable_baselines3.common.env_util import make_vec_env  # noqa: PLC0415

    vec = make_vec_env(make_env, n_envs=4, seed=seed)
    kwargs = dict(n_steps=128, batch_size=128, learning_rate=7e-4, ent_coef=0.01, seed=seed,
                  verbose=0, device="cpu", policy_kwargs={"net_arch": [64, 64]})
    if algo == "maskable-ppo":
        from sb3_contrib import MaskablePPO  # noqa: PLC0415

        model = MaskablePPO("MlpPolicy", vec, **kwargs)
    else:
        from stable_baselines3 import PPO  # noqa: PLC0415

        model = PPO("MlpPolicy", vec, **kwargs)
    model.learn(total_timesteps=steps)
    return {"env": ENV_ID, "task": TASK, "hard": list(HARD), "algo": algo, "steps": steps,
            **evaluate(model, episodes, seed=10_000 + seed, masked=algo == "maskable-ppo")}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--algo", choices=["maskable-ppo", "ppo"], default="maskable-ppo")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    res = run(args.steps, args.seed, args.episodes, args.algo)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"{res['env']}, {res['algo']}, {res['steps']} steps: satisfied "
              f"{res['satisfied']:.0%}, violations {res['violation']:.0%} "
              f"over {args.episodes} episodes")
    return res


if __name__ == "__main__":
    main()
