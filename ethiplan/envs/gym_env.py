"""The product POMDP as a ``gymnasium.Env`` (registered as ``ethiplan/Product-v0``).

Importing this module imports gymnasium and registers the environment;
``ethiplan.make_env`` does both lazily, so ``import ethiplan`` stays light.
``gymnasium.make("ethiplan.envs.gym_env:ethiplan/Product-v0", spec=spec)``
imports and registers in one go.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ethiplan.automata.ldgba import LDGBA
from ethiplan.envs import rng
from ethiplan.envs.batched import resolve_options, start_cells
from ethiplan.product.product import Product, build_product, translate_spec
from ethiplan.spec.model import Spec

ENV_ID = "ethiplan/Product-v0"


class ProductEnv(gym.Env):
    """The product POMDP P x A of a spec (the paper's Definition 3, eqs. 4-8).

    A grid world whose free cells are the states; the agent sees a noisy copy
    of its cell and the exact label set of it, and is rewarded by the LDGBA of
    ``task & hard`` (eq. 6, with the accepting frontier), the soft norms
    (eq. 7) and a step cost. See :mod:`ethiplan.product.product` for the exact
    construction and ``docs/product.md`` for the reasoning.

    ## Action Space
    ``Discrete(A + E)``: ``0..A-1`` are the physical moves (:class:`~ethiplan.product.grid.Move`:
    up, down, left, right, then up-left, up-right, down-left, down-right for
    8-action specs); a move into an obstacle or off the grid stays, and with
    ``motion slip P`` a uniformly random free neighbour replaces the intended
    cell with probability P. ``A + k`` is the epsilon-action to the k-th
    distinct epsilon-jump target of the LDGBA (eq. 4): the cell stays and ``q``
    jumps. It is valid only where the current ``q`` has that jump:
    ``info["action_mask"]`` says which actions are valid, and a masked action
    raises :class:`~ethiplan.product.product.InvalidActionError`.

    ## Observation Space
    ``Dict(observed=Discrete(n), label=Discrete(2**L))``. ``observed`` is a free
    cell index (row-major over the free cells): the true cell with the spec's
    ``observation`` probability, else a uniformly random free neighbour (4- or
    8-neighbourhood); a cell without free neighbours is observed truly.
    ``label`` is the label set of the *true* cell, a bitmask over
    ``spec.label_names`` (bit i = ``label_names[i]``), observed without noise.
    An epsilon-action draws no observation: ``observed`` repeats the previous
    one and ``info["epsilon"]`` is True.

    ## Reward
    On a physical move into ``s'``: ``accept`` (the spec's ``rewards.accept``)
    if the LDGBA transition visits an acceptance set still in the frontier
    (eq. 6; with one acceptance set, every accepting transition), plus the
    soft-norm rewards of the labels of ``s'`` (eq. 7), plus ``rewards.step``.
    An epsilon-action earns 0 (eqs. 5-7).

    ## Starting State
    ``(s0, q0, all acceptance sets)``: ``s0`` uniform over the spec's start
    cells, or with ``random_start`` over the free cells from which the task
    can still be met. The first observation is drawn like every other.

    ## Episode End
    Terminated when the LDGBA enters a trap state (``info["violation"]``: a
    hard norm broke or the task became impossible) if ``end_on_violation``
    (the spec's ``training`` option, default True). Truncated after ``steps``
    steps (``training.steps``, default 800).

    ## Information
    ``action_mask``, ``violation``, ``accepting`` (acceptance reward earned),
    ``round`` (a round of the frontier completed), ``epsilon``, ``cell`` (the
    true cell's index into ``product.pomdp.cells``, which holds its (row,
    column)), ``q``, ``frontier``, ``elapsed``: the keys of
    :data:`ethiplan.envs.batched.INFO_KEYS`, with the same meaning and types
    (Python scalars here, arrays there) as in the batched env.

    ## Arguments
    ``spec`` (a :class:`~ethiplan.spec.model.Spec`), ``ldgba`` (translated from
    ``spec.formula_text()`` when omitted), ``render_mode`` (``"ansi"``),
    ``random_start``, ``end_on_violation``, ``steps`` (override the spec's
    ``training`` options), ``product`` (prebuilt tables).

    ## Version History
    * v0: initial version; ``info["cell"]`` is the cell's index (it was (row,
      column), with the index under ``state``).
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        spec: Spec,
        ldgba: LDGBA | None = None,
        render_mode: str | None = None,
        *,
        random_start: bool | None = None,
        end_on_violation: bool | None = None,
        steps: int | None = None,
        product: Product | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        if product is None:
            product = build_product(spec, ldgba if ldgba is not None else translate_spec(spec))
        # `spec` is gymnasium's EnvSpec attribute; the ethiplan spec is `eth_spec`.
        self.eth_spec = spec
        self.product = p = product
        self.render_mode = render_mode
        self.random_start, self.end_on_violation, self.steps = resolve_options(
            spec, random_start, end_on_violation, steps)
        self.start_cells = start_cells(p, self.random_start)
        g = p.pomdp
        self.observation_space = spaces.Dict(
            {"observed": spaces.Discrete(g.num_states), "label": spaces.Discrete(g.num_label_codes)}
        )
        self.action_space = spaces.Discrete(p.num_actions)
        # Python lists: scalar indexing into them is several times faster than numpy's.
        self._move = g.move.tolist()
        self._slip_thr = rng.threshold(g.slip) if g.slip > 0 else 0
        self._slip_nb = g.slip_nb.tolist()
        self._slip_count = g.slip_count.tolist()
        self._obs_thr = rng.threshold(g.accuracy)
        self._obs_noise = g.accuracy < 1
        self._obs_nb = g.obs_nb.tolist()
        self._obs_count = g.obs_count.tolist()
        self._label = g.label_code.tolist()
        self._next_z = p.next_z.tolist()
        self._reward = p.reward.tolist()
        self._violation = p.violation.tolist()
        self._accept = p.accept.tolist()
        self._round = p.round_end.tolist()
        self._eps_next = p.eps_next.tolist()
        self._A = p.num_physical
        self._key: int | None = None
        self._counter = 0
        self._cell = 0
        self._z = p.initial_z
        self._observed = 0
        self._t = 0
        self._last_action: int | None = None

    # -- random draws (the scheme of ethiplan.envs.rng, one copy) -------------

    def _draw(self, stream: int) -> int:
        return rng.draw(self._key, self._counter, stream)

    def _observe(self, cell: int) -> int:
        if not self._obs_noise:
            return cell
        x = self._draw(rng.STREAM_OBS)
        if (x >> 32) < self._obs_thr:
            return cell
        return self._obs_nb[cell][((x & 0xFFFFFFFF) * self._obs_count[cell]) >> 32]

    def _info(self, violation=False, accepting=False, rnd=False, epsilon=False) -> dict[str, Any]:
        p = self.product
        return {
            "action_mask": p.mask[self._z].copy(),
            "violation": violation,
            "accepting": accepting,
            "round": rnd,
            "epsilon": epsilon,
            "cell": self._cell,
            "q": p.q_of(self._z),
            "frontier": p.frontier_of(self._z),
            "elapsed": self._t,
        }

    def _obs(self) -> dict[str, int]:
        return {"observed": self._observed, "label": self._label[self._cell]}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._key, self._counter = rng.key_of(seed), 0
        elif self._key is None:
            # Unseeded: a key from gymnasium's entropy-seeded generator.
            self._key, self._counter = rng.key_of(int(self.np_random.integers(2**62))), 0
        x = self._draw(rng.STREAM_START)
        self._cell = self.start_cells[((x & 0xFFFFFFFF) * len(self.start_cells)) >> 32]
        self._observed = self._observe(self._cell)
        self._z = self.product.initial_z
        self._t = 0
        self._counter += 1
        self._last_action = None
        return self._obs(), self._info()

    def step(self, action):
        if self._key is None:
            raise RuntimeError("ProductEnv.step() called before reset()")
        a = int(action)
        p = self.product
        z, s = self._z, self._cell
        if not (0 <= a < self._A):
            p.check_action(z, a)
        if a >= self._A:
            self._z = self._eps_next[z][a - self._A]
            reward, violation, accepting, rnd, eps = 0.0, False, False, False, True
        else:
            s2 = self._move[s][a]
            if self._slip_thr:
                x = self._draw(rng.STREAM_MOTION)
                if (x >> 32) < self._slip_thr:
                    s2 = self._slip_nb[s][((x & 0xFFFFFFFF) * self._slip_count[s]) >> 32]
            reward = self._reward[z][s2]
            violation = self._violation[z][s2]
            accepting = self._accept[z][s2]
            rnd = self._round[z][s2]
            eps = False
            self._z = self._next_z[z][s2]
            self._cell = s2
            self._observed = self._observe(s2)
        self._counter += 1
        self._t += 1
        self._last_action = a
        terminated = bool(violation and self.end_on_violation)
        # The time limit is the spec's, so it is handled here rather than by TimeLimit.
        truncated = self._t >= self.steps
        return self._obs(), float(reward), terminated, truncated, self._info(
            violation, accepting, rnd, eps)

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        g = self.product.pomdp
        grid = self.eth_spec.grid
        true_cell, seen = g.cells[self._cell], g.cells[self._observed]
        lines = []
        for r in range(grid.height):
            row = []
            for c in range(grid.width):
                sym = grid.rows[r][c]
                if (r, c) == true_cell:
                    sym = "@"
                elif (r, c) == seen:
                    sym = "o"
                row.append(sym[:1])
            lines.append(" ".join(row))
        p = self.product
        act = "-" if self._last_action is None else p.action_name(self._last_action)
        lines.append(
            f"step {self._t}  action {act}  true {true_cell} (@)  observed {seen}"
            f"{' (o)' if seen != true_cell else ''}  q {p.q_of(self._z)}  "
            f"frontier {p.frontier_of(self._z):0{max(1, p.num_sets)}b}"
        )
        return "\n".join(lines) + "\n"


def register() -> None:
    """Register ``ethiplan/Product-v0`` with gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="ethiplan.envs.gym_env:ProductEnv")


register()
