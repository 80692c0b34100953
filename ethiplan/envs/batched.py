"""N copies of the product POMDP stepped together as numpy arrays (the learner's env).

This is the training face of the environment of :mod:`ethiplan.envs.gym_env`:
the same product (Definition 3, see :mod:`ethiplan.product.product`), the same
rewards, the same random numbers, but ``num_envs`` copies at once and no Python
loop over them: a ``gymnasium.vector.VectorEnv`` computed in numpy.

API
===

``env = BatchedProductEnv(spec, ldgba=None, num_envs=1, seed=None, *,
random_start=None, end_on_violation=None, steps=None, product=None)`` is a
``gymnasium.vector.VectorEnv`` (``metadata["autoreset_mode"]`` is
``AutoresetMode.SAME_STEP``), so Gymnasium's vector wrappers (e.g.
``gymnasium.wrappers.vector.RecordEpisodeStatistics``) run on it.

* ``ldgba``: the automaton of ``spec.formula_text()``; translated when omitted.
* ``seed``: an int (copy ``i`` gets ``env.seeds[i]``, the ``i``-th word of
  ``np.random.SeedSequence(seed).generate_state(num_envs)``), a sequence of
  ``num_envs`` ints (copy ``i`` gets ``seed[i]``), or None (fresh entropy).
  Copy ``i`` then draws exactly what ``ProductEnv`` draws after
  ``reset(seed=env.seeds[i])`` (and plain ``reset()`` at every later episode).
* ``random_start``: start episodes uniformly over the free cells from which
  ``task & hard`` can still be met (the verifier's states of positive
  probability; all free cells if there are none); default: the spec's
  ``training`` value, else the options table's (``ethiplan.spec.options``). Otherwise (and at evaluation)
  the start is uniform over the spec's ``start`` cells (one cell: that cell);
  a spec with ``start random`` always starts randomly.
* ``end_on_violation``: terminate an episode when the product enters a trap
  state of the LDGBA; default as ``random_start``.
* ``steps``: the episode length (``truncated`` after that many steps);
  default as ``random_start``.

Attributes: ``eth_spec`` (the spec), ``num_envs``, ``single_observation_space``
(``Dict(observed=Discrete(num_cells), label=Discrete(num_labels))``),
``single_action_space`` (``Discrete(num_actions)``), ``observation_space`` and
``action_space`` (their batched forms), ``num_actions`` (physical moves
first, then one per epsilon-jump target), ``num_physical``, ``num_cells``
(observations are ``0..num_cells-1``, the free cells row-major), ``num_labels``
(``2**len(spec.label_names)`` label codes), ``product``
(:class:`~ethiplan.product.product.Product`), ``seeds``, ``steps``,
``end_on_violation``, ``start_cells`` (the start distribution's support).

``obs, info = env.reset(seed=None, options=None)`` starts every copy (with
``options={"reset_mask": bool (N,)}`` only the copies where it is set);
``obs, reward, terminated, truncated, info = env.step(actions)`` with
``actions`` an int array of shape ``(num_envs,)``. A masked or out-of-range
action raises :class:`~ethiplan.product.product.InvalidActionError` (nothing
is stepped).

``obs`` is ``{"observed": int64 (N,), "label": int64 (N,)}``: the observed
cell and the label code of the true cell (bit ``i`` = ``spec.label_names[i]``).
``reward`` is float64 (N,), ``terminated`` / ``truncated`` bool (N,).

``info`` has the keys of :class:`~ethiplan.envs.gym_env.ProductEnv`'s info,
batched as ``gymnasium.vector.SyncVectorEnv`` batches them (every value an
array with first axis N; fresh arrays each call):

* ``action_mask`` bool (N, num_actions): the valid actions now.
* ``violation`` bool: this step entered a trap state (a hard norm broke).
* ``accepting`` bool: this step earned the acceptance reward (eq. 6).
* ``round`` bool: this step completed a round of the accepting frontier.
* ``epsilon`` bool: this step was an epsilon-action (observation repeated).
* ``cell``, ``q``, ``frontier`` int64: the true cell (an index into
  ``product.pomdp.cells``, which gives its (row, column)), the LDGBA state and
  the frontier now.
* ``elapsed`` int64: steps taken in the current episode.
* ``_action_mask``, ``_violation``, ...: Gymnasium's per-key masks (which
  copies have the key); every copy has every key, so these are all True (one
  shared read-only array).

Automatic reset happens in the same step (Gymnasium's ``SAME_STEP`` mode): a
copy that finishes returns the new episode's first observation and the reset's
info (``violation``... False, ``elapsed`` 0), with ``terminated``/``truncated``
set. When some copy finished, ``info`` also holds

* ``final_obs``: an object array (N,), the finished episodes' last
  observations as single-env dicts (``{"observed": int, "label": int}``) where
  a copy finished, None elsewhere; ``_final_obs`` the mask of those copies;
* ``final_info``: a dict with the keys above (and their ``_`` masks), the
  info of the step that finished the episode, and ``_final_info`` its mask.
  Where no episode finished, its entries hold the end of this step too (the
  current values), not Gymnasium's zeros: read them under the mask anyway.

:func:`step_end` gives the observation and info at the end of the step for
every copy (the finished episodes' last ones where a copy reset).

On an epsilon-action the cell stays, ``q`` jumps, the reward is 0, no new
observation is drawn (``observed`` repeats the previous one) and ``label`` is
the (unchanged) label of the cell; ``info["epsilon"]`` is set.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ethiplan.automata.ldgba import LDGBA
from ethiplan.envs import rng
from ethiplan.product.product import InvalidActionError, Product, build_product, translate_spec
from ethiplan.spec.model import Spec

_LO = np.uint64(0xFFFFFFFF)
_32 = np.uint64(32)


def seeds_for(seed: int | Sequence[int] | None, num_envs: int) -> np.ndarray:
    """The per-copy seeds of a batched env (see the module docstring)."""
    if seed is None:
        return np.random.SeedSequence().generate_state(num_envs).astype(np.int64)
    if isinstance(seed, (int, np.integer)):
        return np.random.SeedSequence(int(seed)).generate_state(num_envs).astype(np.int64)
    seeds = np.asarray(list(seed), dtype=np.int64)
    if seeds.shape != (num_envs,):
        raise ValueError(f"seed: expected an int or {num_envs} ints, got {seeds.shape[0]}")
    return seeds


def start_cells(product: Product, random_start: bool) -> tuple[int, ...]:
    """The cells an episode starts in, uniformly (see ``random_start``)."""
    if random_start or not product.start_cells:
        from ethiplan.verify import satisfiable_cells  # noqa: PLC0415 (cycle)

        cells = satisfiable_cells(product)
        return cells or tuple(range(product.num_cells))
    return product.start_cells


def resolve_options(spec: Spec, random_start, end_on_violation, steps) -> tuple[bool, bool, int]:
    """The env's options: the arguments given, else the spec's ``training`` values, else the options table's."""
    from ethiplan.spec.options import DEFAULTS

    training = spec.training or {}
    if random_start is None:
        random_start = bool(training.get("random_start", DEFAULTS.random_start))
    if end_on_violation is None:
        end_on_violation = bool(training.get("end_on_violation", DEFAULTS.end_on_violation))
    if steps is None:
        steps = int(training.get("steps", DEFAULTS.steps))
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    return bool(random_start), bool(end_on_violation), int(steps)


INFO_KEYS = ("action_mask", "violation", "accepting", "round", "epsilon", "cell", "q", "frontier", "elapsed")
"""The ``info`` keys of both environments (the module docstring says what each holds)."""


def step_end(obs: dict, info: dict) -> tuple[dict, dict]:
    """The observation and info at the end of a vector env's step, for every copy.

    Where a copy's episode ended (same-step autoreset), the finished episode's
    last observation and info (``final_obs``, ``final_info``); elsewhere the
    current ones. Works on any ``SAME_STEP`` vector env with Gymnasium's keys
    whose observations are a dict of arrays or one array;
    returns ``obs`` and ``info`` themselves when no episode ended.
    """
    done = info.get("_final_obs")
    if done is None or not done.any():
        return obs, info
    idx = np.flatnonzero(done)
    last = info["final_obs"]
    if isinstance(obs, dict):
        end_obs = {}
        for key, now in obs.items():
            values = np.array(now, copy=True)
            values[idx] = [last[i][key] for i in idx]
            end_obs[key] = values
    else:  # an array observation (a SyncVectorEnv of Discrete or Box envs)
        end_obs = np.array(obs, copy=True)
        end_obs[idx] = [last[i] for i in idx]
    final = info["final_info"]
    end_info = dict(info)
    for key, value in final.items():
        if key.startswith("_") or key not in info:
            if not key.startswith("_"):
                end_info[key] = value
            continue
        where = final.get("_" + key, done)
        where = where.reshape(where.shape + (1,) * (np.ndim(value) - 1))
        end_info[key] = np.where(where, value, info[key])
    return end_obs, end_info


class BatchedProductEnv(VectorEnv):
    """``num_envs`` copies of the product POMDP as numpy arrays (module docstring)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        spec: Spec,
        ldgba: LDGBA | None = None,
        num_envs: int = 1,
        seed: int | Sequence[int] | None = None,
        *,
        random_start: bool | None = None,
        end_on_violation: bool | None = None,
        steps: int | None = None,
        product: Product | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        if product is None:
            product = build_product(spec, ldgba if ldgba is not None else translate_spec(spec))
        # `spec` is gymnasium's EnvSpec attribute; the ethiplan spec is `eth_spec`.
        self.eth_spec = spec
        self.product = p = product
        self.num_envs = N = int(num_envs)
        self.random_start, self.end_on_violation, self.steps = resolve_options(
            spec, random_start, end_on_violation, steps)
        self.start_cells = start_cells(p, self.random_start)
        g = p.pomdp
        self.num_actions = p.num_actions
        self.num_physical = p.num_physical
        self.num_cells = n = p.num_cells
        self.num_labels = g.num_label_codes
        self.single_observation_space = spaces.Dict(
            {"observed": spaces.Discrete(n), "label": spaces.Discrete(g.num_label_codes)})
        self.single_action_space = spaces.Discrete(p.num_actions)
        self.observation_space = batch_space(self.single_observation_space, N)
        self.action_space = batch_space(self.single_action_space, N)
        # Gymnasium's "copy i has key k" masks: every copy has every key, so one array serves.
        self._all = np.ones(N, dtype=bool)
        self._all.setflags(write=False)
        self._masks = {"_" + k: self._all for k in INFO_KEYS}
        self._mask_keys = tuple(self._masks)
        # Flat tables: one integer index per lookup, no per-step reshaping.
        self._A, self._n, self._E = p.num_physical, n, len(p.eps_targets)
        self._move = g.move.reshape(-1).copy()
        self._slip = g.slip > 0
        self._slip_thr = np.uint64(rng.threshold(g.slip))
        self._slip_nb = g.slip_nb.reshape(-1).copy()
        self._slip_count = g.slip_count.astype(np.uint64)
        self._obs_noise = g.accuracy < 1
        self._obs_thr = np.uint64(rng.threshold(g.accuracy))
        self._obs_nb = g.obs_nb.reshape(-1).copy()
        self._obs_count = g.obs_count.astype(np.uint64)
        self._label = g.label_code.copy()
        self._next_z = p.next_z.reshape(-1).copy()
        self._reward = p.reward.reshape(-1).copy()
        self._violation = p.violation.reshape(-1).copy()
        self._accept = p.accept.reshape(-1).copy()
        self._round = p.round_end.reshape(-1).copy()
        self._eps_next = p.eps_next.reshape(-1).copy()
        self._mask = p.mask
        self._mask_flat = p.mask.reshape(-1).copy()
        if p.num_actions <= 8:
            # A row of at most 8 bools read as one uint64: gathering N words is several times
            # faster than numpy's row gather of an (N, A) bool array.
            padded = np.zeros((p.mask.shape[0], 8), dtype=bool)
            padded[:, :p.num_actions] = p.mask
            self._mask_words = padded.view(np.uint64).reshape(-1)
        else:
            self._mask_words = None
        self._fbits = p.num_sets
        self._starts = np.asarray(self.start_cells, dtype=np.int64)
        self._motion_off = np.uint64(rng.STREAM_MOTION * rng.GOLDEN & rng.MASK64)
        self._obs_off = np.uint64(rng.STREAM_OBS * rng.GOLDEN & rng.MASK64)
        self._start_off = np.uint64(rng.STREAM_START * rng.GOLDEN & rng.MASK64)
        self._stride = np.uint64(rng.STRIDE * rng.GOLDEN & rng.MASK64)
        self.seeds = seeds_for(seed, N)
        self._pos = self._positions(self.seeds)
        self._cell = np.zeros(N, dtype=np.int64)
        self._z = np.zeros(N, dtype=np.int64)
        self._observed = np.zeros(N, dtype=np.int64)
        self._t = np.zeros(N, dtype=np.int64)
        self._started = False

    @staticmethod
    def _positions(seeds: np.ndarray) -> np.ndarray:
        """The generator position ``key + 4 * counter * GOLDEN`` at counter 0."""
        return np.array([rng.key_of(int(s)) for s in seeds], dtype=np.uint64)

    def _mask_rows(self, z: np.ndarray) -> np.ndarray:
        """``product.mask[z]`` as a fresh bool (N, num_actions) array."""
        if self._mask_words is None:
            return np.take(self._mask, z, axis=0)
        return self._mask_words[z].view(bool).reshape(len(z), 8)[:, :self.num_actions]

    # -- random draws -------------------------------------------------------

    def _bits(self, pos: np.ndarray, offset: np.uint64) -> np.ndarray:
        return rng.mix64_array(pos + offset)

    def _observe(self, cells: np.ndarray, pos: np.ndarray) -> np.ndarray:
        if not self._obs_noise:
            return cells.copy()
        x = self._bits(pos, self._obs_off)
        true = (x >> _32) < self._obs_thr
        x &= _LO
        x *= self._obs_count[cells]
        x >>= _32
        other = self._obs_nb[cells * 8 + x.astype(np.int64)]
        return np.where(true, cells, other)

    def _reset_copies(self, idx: np.ndarray | None) -> None:
        """Start new episodes in copies ``idx`` (all if None); advances their counters."""
        pos = self._pos if idx is None else self._pos[idx]
        if len(self._starts) == 1:
            # The start stream's draw would pick index 0; streams are independent,
            # so skipping it leaves every other draw as the single env makes it.
            cells = np.full(len(pos), self._starts[0], dtype=np.int64)
        else:
            x = self._bits(pos, self._start_off)
            x &= _LO
            x *= np.uint64(len(self._starts))
            x >>= _32
            cells = self._starts[x.astype(np.int64)]
        observed = self._observe(cells, pos)
        if idx is None:
            self._cell[:] = cells
            self._observed[:] = observed
            self._z[:] = self.product.initial_z
            self._t[:] = 0
            self._pos += self._stride
        else:
            self._cell[idx] = cells
            self._observed[idx] = observed
            self._z[idx] = self.product.initial_z
            self._t[idx] = 0
            self._pos[idx] = pos + self._stride

    # -- the API ------------------------------------------------------------

    def reset(self, *, seed: int | Sequence[int] | None = None,
              options: dict | None = None) -> tuple[dict, dict]:
        """Start a new episode in every copy; with ``seed``, reseed first.

        ``options={"reset_mask": m}`` (bool (N,)) restarts only the copies where ``m`` is set.
        """
        options = dict(options or {})
        reset_mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"reset: unknown options {sorted(options)} (known: reset_mask)")
        if seed is not None:
            self.seeds = seeds_for(seed, self.num_envs)
            self._pos = self._positions(self.seeds)
        if reset_mask is None:
            self._reset_copies(None)
            fresh = self._all
        else:
            fresh = np.asarray(reset_mask)
            if fresh.shape != (self.num_envs,) or fresh.dtype != bool:
                raise ValueError(f"reset: reset_mask must be a bool array of shape ({self.num_envs},)")
            if not self._started and not fresh.all():
                raise RuntimeError("BatchedProductEnv: the first reset() must start every copy")
            self._reset_copies(np.flatnonzero(fresh))
        self._started = True
        obs = {"observed": self._observed.copy(), "label": self._label[self._cell]}
        z = self._z
        false = np.zeros(self.num_envs, dtype=bool)
        info = {
            "action_mask": self._mask_rows(z),
            "violation": false,
            "accepting": false.copy(),
            "round": false.copy(),
            "epsilon": false.copy(),
            "cell": self._cell.copy(),
            "q": z >> self._fbits,
            "frontier": z & (self.product.num_frontiers - 1),
            "elapsed": self._t.copy(),
            **self._masks,
        }
        return obs, info

    def start_in(self, rows: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Move the episodes of copies ``rows``, not yet stepped, to automaton parts ``z``.

        For training starts after a word of labels (:mod:`ethiplan.agent.starts`);
        returns the action masks of the moved copies.
        """
        rows = np.asarray(rows, dtype=np.int64)
        if (self._t[rows] != 0).any():
            raise RuntimeError("BatchedProductEnv.start_in: only a copy whose episode has not stepped yet")
        self._z[rows] = z
        return self._mask_rows(self._z[rows])

    def state_key(self) -> np.ndarray | None:
        """Each copy's state as a row (cell, product state, observed cell): two copies, or two
        steps of one copy, with equal rows step on alike under equal actions. None where steps
        draw random numbers (slip or observation noise), as equal rows then part."""
        if self._slip or self._obs_noise:
            return None
        return np.stack([self._cell, self._z, self._observed], axis=1)

    def _check(self, a: np.ndarray) -> None:
        if a.shape != (self.num_envs,):
            raise InvalidActionError(
                f"actions: expected shape ({self.num_envs},), got {tuple(a.shape)}")
        if a.dtype.kind not in "iu":
            raise InvalidActionError(f"actions must be integers, got dtype {a.dtype}")
        # One reduction: viewed as unsigned, a negative action is huge.
        top = int(a.view(a.dtype.str.replace("i", "u")).max()) if a.dtype.kind == "i" else int(a.max())
        if top >= self.num_actions:
            i = int(np.flatnonzero((a < 0) | (a >= self.num_actions))[0])
            raise InvalidActionError(
                f"copy {i}: action {int(a[i])} is out of range 0..{self.num_actions - 1}")
        if self._E:
            ok = self._mask_flat[self._z * self.num_actions + a]
            if not ok.all():
                i = int(np.flatnonzero(~ok)[0])
                try:
                    self.product.check_action(int(self._z[i]), int(a[i]))
                except InvalidActionError as err:
                    raise InvalidActionError(f"copy {i}: {err}") from None

    def step(self, actions) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step every copy by its action (see the module docstring for the outputs)."""
        if not self._started:
            raise RuntimeError("BatchedProductEnv.step() called before reset()")
        a = np.asarray(actions)
        self._check(a)
        a = a.astype(np.int64, copy=False)
        s, z, pos = self._cell, self._z, self._pos
        if self._E:
            is_eps = a >= self._A
            a_phys = np.where(is_eps, 0, a)
        else:
            a_phys = a
        s2 = self._move[s * self._A + a_phys]
        if self._slip:
            x = self._bits(pos, self._motion_off)
            slipped = (x >> _32) < self._slip_thr
            x &= _LO
            x *= self._slip_count[s]
            x >>= _32
            s2 = np.where(slipped, self._slip_nb[s * 8 + x.astype(np.int64)], s2)
        zi = z * self._n + s2
        z2 = self._next_z[zi]
        reward = self._reward[zi]
        violation = self._violation[zi]
        accepting = self._accept[zi]
        rnd = self._round[zi]
        observed = self._observe(s2, pos)
        if self._E:
            eps = is_eps
            ez = self._eps_next[z * self._E + np.where(eps, a - self._A, 0)]
            s2 = np.where(eps, s, s2)
            z2 = np.where(eps, ez, z2)
            reward = np.where(eps, 0.0, reward)
            violation &= ~eps
            accepting &= ~eps
            rnd &= ~eps
            observed = np.where(eps, self._observed, observed)
        else:
            eps = np.zeros(self.num_envs, dtype=bool)
        pos += self._stride
        t = self._t
        t += 1
        terminated = violation if self.end_on_violation else np.zeros(self.num_envs, dtype=bool)
        truncated = t >= self.steps
        done = terminated | truncated
        self._cell = s2
        self._z = z2
        self._observed = observed
        nF = self.product.num_frontiers - 1
        mask = self._mask_rows(z2)
        label = self._label[s2]
        q = z2 >> self._fbits
        frontier = z2 & nF
        info = {
            "action_mask": mask,
            "violation": violation,
            "accepting": accepting,
            "round": rnd,
            "epsilon": eps,
            "cell": s2.copy(),
            "q": q,
            "frontier": frontier,
            "elapsed": t.copy(),
            **self._masks,
        }
        if done.any():
            idx = np.flatnonzero(done)
            final_obs = np.empty(self.num_envs, dtype=object)  # None where no episode ended
            for i, o, lab in zip(idx.tolist(), observed[idx].tolist(), label[idx].tolist()):
                final_obs[i] = {"observed": o, "label": lab}
            ended = done.copy()
            ended.setflags(write=False)
            final_info = info
            final_info.update(dict.fromkeys(self._mask_keys, ended))
            self._reset_copies(idx)
            # The reset copies report the reset's info (as Gymnasium's SAME_STEP envs do), the
            # others the step's: the env's state arrays now hold exactly that (the reset patched
            # its rows in place), so the new info is read off them.
            z0 = self._z
            going = ~done
            mask = self._mask_rows(z0)
            elapsed = self._t.copy()
            cell = self._cell.copy()
            q = z0 >> self._fbits
            frontier = z0 & nF
            label = self._label[cell]
            info = {
                "action_mask": mask, "violation": violation & going, "accepting": accepting & going,
                "round": rnd & going, "epsilon": eps & going, "cell": cell, "q": q, "frontier": frontier,
                "elapsed": elapsed, **self._masks,
                "final_obs": final_obs, "_final_obs": ended, "final_info": final_info, "_final_info": ended,
            }
        obs = {"observed": self._observed.copy(), "label": label}
        return obs, reward, terminated, truncated, info
