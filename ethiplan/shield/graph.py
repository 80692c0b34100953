"""The belief-support shield: a finite graph over belief supports and its safe core.

A *belief support* B is the set of product states ``(s, q)`` (cell, LDGBA
state) the agent may be in, given the actions it took and the observations
and labels it received; probabilities are ignored, only which transitions and
observations are possible matters (the belief-support abstraction of
Chatterjee, Chmelík, Gupta and Kanodia, "Qualitative analysis of POMDPs with
temporal logic specifications for robotics applications", ICRA 2015; used for
shielding by Junges, Jansen and Seshia, "Enforcing almost-sure reachability in
POMDPs", CAV 2021, and Carr, Jansen, Junges and Topcu, "Safe reinforcement
learning via shielding under partial observability", AAAI 2023).

Update (the product of Definition 3, eqs. 4 and 8)
    After a physical action ``a`` with observation ``o`` and label code ``l``:
    ``B' = {(t, succ[q][L(t)]) : (s, q) in B, T(s, a, t) > 0, L(t) = l,
    Omega(t, o) > 0}``, slips included. After an epsilon-action (one jump
    target ``q*``): ``B' = {(s, q*) : (s, q) in B}``; there is no new
    observation. At the start: ``B0 = {(c, q0) : c a start cell, L(c) = l,
    Omega(c, o) > 0}`` (the start cell's label is not read by the automaton,
    but it is observed, so it narrows the support).

Bad states and the greatest fixpoint
    A product state is bad when ``q`` is a trap state of the LDGBA (no
    accepting continuation: a hard norm broke, or the task became impossible;
    :mod:`ethiplan.product.product`). A support is *safe* when it holds no bad
    state and some valid action leads, for every possible observation and
    label, to a safe support. This is the greatest fixpoint
    ``Safe = nu X. {B : no trap in B, exists a, Post(B, a) subset of X}``, computed
    on the supports reachable from the start supports (every action, every
    outcome). ``Allowed(B)`` are the valid actions with ``Post(B, a)`` inside
    ``Safe``: an agent that only ever takes allowed actions never enters a
    trap, whatever the noise does, and always has an allowed action.

The frontier of the product is not part of a support: traps and the validity
of epsilon-actions depend on ``q`` only. Since labels are observed exactly and
``succ`` is deterministic, every reachable support holds a single ``q`` in
practice; the construction does not rely on it (an epsilon-action is valid in
a support when it is valid for every state in it).

Everything is numbered and stored as integer tables (:class:`Shield`), so the
wrapper (:mod:`ethiplan.shield.wrapper`) updates the supports of N copies with
one ``np.searchsorted``.
"""

from __future__ import annotations

import hashlib
from array import array
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ethiplan.errors import EthiplanError

FORMAT_VERSION = 1
"""Bumped whenever the tables' meaning changes (invalidates cached shields)."""

MAX_SUPPORTS = 100_000
"""Default cap on the number of belief supports (:class:`ShieldTooLargeError`)."""


class ShieldError(EthiplanError):
    """The shield cannot be built for this spec."""


class UnsafeStartError(ShieldError):
    """From some start support no action keeps the hard norms for sure."""


class ShieldTooLargeError(ShieldError):
    """The number of reachable belief supports exceeds the cap."""


@dataclass(frozen=True, eq=False)
class Shield:
    """The support graph of a product, its safe supports and allowed actions.

    Attributes:
        num_supports: S, the reachable supports (numbered in BFS order).
        num_actions: the product's actions (moves, then epsilon-jumps).
        num_physical: the moves.
        num_q: the LDGBA states; a product state is ``x = cell * num_q + q``.
        num_labels: label codes (``2**len(spec.label_names)``).
        num_outcomes: ``num_cells * num_labels``; outcome ``o * num_labels + l``.
        members_ptr, members: support ``i`` holds the product states
            ``members[members_ptr[i]:members_ptr[i + 1]]`` (sorted).
        trap: ``(S,)`` the support holds a trap state.
        safe: ``(S,)`` the support is in the greatest fixpoint.
        allowed: ``(S, A)`` the allowed actions (all False where not safe).
        keys, succ: the transitions, sorted by
            ``key = (support * A + action) * num_outcomes + outcome`` (outcome 0
            for epsilon-actions); ``succ[j]`` is the successor support of ``keys[j]``.
        start_sets: the start distributions' supports (cell numbers) it was built for.
        init_keys, init_succ: the start supports, sorted by
            ``key = start_set * num_outcomes + outcome``.
        fingerprint: a hash of the model the tables were built from (the supports of
            motion and observation, the labels, the automaton; not the start sets).
    """

    num_supports: int
    num_actions: int
    num_physical: int
    num_q: int
    num_labels: int
    num_outcomes: int
    members_ptr: np.ndarray
    members: np.ndarray
    trap: np.ndarray
    safe: np.ndarray
    allowed: np.ndarray
    keys: np.ndarray
    succ: np.ndarray
    start_sets: tuple[tuple[int, ...], ...]
    init_keys: np.ndarray
    init_succ: np.ndarray
    fingerprint: str

    # -- queries --------------------------------------------------------------

    def support(self, sid: int) -> list[tuple[int, int]]:
        """The product states ``(cell, q)`` of support ``sid``."""
        xs = self.members[self.members_ptr[sid]: self.members_ptr[sid + 1]]
        return [(int(x) // self.num_q, int(x) % self.num_q) for x in xs]

    def start_index(self, cells: Sequence[int]) -> int:
        """The index of the start set ``cells`` (ValueError if not built for it)."""
        want = tuple(sorted(int(c) for c in cells))
        for i, s in enumerate(self.start_sets):
            if s == want:
                return i
        raise ValueError(f"the shield was built for other start cells than {list(want)}")

    def initial(self, start: int, observed: np.ndarray, label: np.ndarray) -> np.ndarray:
        """The start supports of copies that observed ``observed`` with label ``label``."""
        key = start * self.num_outcomes + np.asarray(observed, np.int64) * self.num_labels + label
        return self._lookup(self.init_keys, self.init_succ, key, "start")

    def advance(self, sid: np.ndarray, action: np.ndarray, observed: np.ndarray,
                label: np.ndarray) -> np.ndarray:
        """The supports after ``action`` with the new observation and label (vectorised)."""
        a = np.asarray(action, np.int64)
        outcome = np.where(a >= self.num_physical, 0, np.asarray(observed, np.int64) * self.num_labels + label)
        key = (np.asarray(sid, np.int64) * self.num_actions + a) * self.num_outcomes + outcome
        return self._lookup(self.keys, self.succ, key, "transition")

    @staticmethod
    def _lookup(keys: np.ndarray, values: np.ndarray, key: np.ndarray, what: str) -> np.ndarray:
        if not len(keys):
            raise RuntimeError(f"shield: the support graph has no {what} at all")
        idx = np.searchsorted(keys, key)
        idx = np.minimum(idx, len(keys) - 1)
        found = keys[idx] == key
        if not found.all():
            # Only a trap support (never expanded) or an impossible outcome gets here;
            # the wrapper refuses blocked actions, so this is a bug.
            raise RuntimeError(f"shield: {what} key {int(key[~found][0])} is not in the support graph")
        return values[idx]

    def describe(self, sid: int, product) -> str:
        """Support ``sid`` as text: ``{(r, c) q1, ...}``."""
        cells = product.pomdp.cells
        return "{" + ", ".join(f"({cells[s][0]}, {cells[s][1]}) q{q}" for s, q in self.support(sid)) + "}"

    def wrap(self, env):
        """``env`` (a batched product env) behind this shield: a :class:`~ethiplan.shield.ShieldedBatchedEnv`."""
        from ethiplan.shield.wrapper import ShieldedBatchedEnv

        return ShieldedBatchedEnv(env, self)

    # -- storage --------------------------------------------------------------

    def arrays(self) -> dict[str, np.ndarray]:
        """Every table as a plain array (for ``np.savez``; see :mod:`ethiplan.shield.cache`)."""
        lens = np.array([len(s) for s in self.start_sets], dtype=np.int64)
        flat = np.array([c for s in self.start_sets for c in s], dtype=np.int64)
        meta = np.array([FORMAT_VERSION, self.num_supports, self.num_actions, self.num_physical,
                         self.num_q, self.num_labels, self.num_outcomes], dtype=np.int64)
        return {
            "meta": meta, "fingerprint": np.array(self.fingerprint),
            "members_ptr": self.members_ptr, "members": self.members, "trap": self.trap,
            "safe": self.safe, "allowed": self.allowed, "keys": self.keys, "succ": self.succ,
            "start_lens": lens, "start_cells": flat, "init_keys": self.init_keys,
            "init_succ": self.init_succ,
        }

    @classmethod
    def from_arrays(cls, data) -> "Shield":
        """The inverse of :meth:`arrays` (KeyError/ValueError on a malformed table)."""
        meta = [int(x) for x in data["meta"]]
        if meta[0] != FORMAT_VERSION:
            raise ValueError(f"shield format {meta[0]}, expected {FORMAT_VERSION}")
        lens = data["start_lens"].tolist()
        flat = data["start_cells"].tolist()
        sets, i = [], 0
        for n in lens:
            sets.append(tuple(flat[i:i + n]))
            i += n
        return cls(
            num_supports=meta[1], num_actions=meta[2], num_physical=meta[3], num_q=meta[4],
            num_labels=meta[5], num_outcomes=meta[6],
            members_ptr=data["members_ptr"], members=data["members"], trap=data["trap"],
            safe=data["safe"], allowed=data["allowed"], keys=data["keys"], succ=data["succ"],
            start_sets=tuple(sets), init_keys=data["init_keys"], init_succ=data["init_succ"],
            fingerprint=str(data["fingerprint"]),
        )


# -- construction ---------------------------------------------------------------


def default_start_sets(product, random_start: bool = False) -> tuple[tuple[int, ...], ...]:
    """The start sets a run needs: the spec's start (evaluation) and the training start."""
    from ethiplan.envs.batched import start_cells

    sets = [tuple(sorted(start_cells(product, False)))]
    if random_start:
        extra = tuple(sorted(start_cells(product, True)))
        if extra not in sets:
            sets.append(extra)
    return tuple(sets)


class _Model:
    """The parts of a product the construction reads, as Python lists."""

    def __init__(self, product) -> None:
        g, ldgba = product.pomdp, product.ldgba
        self.n, self.A, self.nq = g.num_states, product.num_physical, ldgba.num_states
        self.E = len(product.eps_targets)
        self.L = g.num_label_codes
        self.label = [int(x) for x in g.label_code]
        letter = [int(x) for x in product.letter]
        self.post = [[sorted(t for t, p in g.transition(s, a).items() if p > 0) for a in range(self.A)]
                     for s in range(self.n)]
        self.obs = [sorted(o for o, p in g.observation(t).items() if p > 0) for t in range(self.n)]
        self.succ_q = [[ldgba.succ[q][letter[t]] for t in range(self.n)] for q in range(self.nq)]
        self.trap = [q in ldgba.trap for q in range(self.nq)]
        self.eps = [tuple(ldgba.epsilon[q]) for q in range(self.nq)]
        self.eps_targets = tuple(product.eps_targets)
        self.q0 = ldgba.initial

    def fingerprint(self) -> str:
        """A hash of the model (not of the start sets: a shield may serve several)."""
        text = repr((FORMAT_VERSION, self.n, self.A, self.nq, self.L, self.label, self.post, self.obs,
                     self.succ_q, self.trap, self.eps, self.eps_targets, self.q0))
        return hashlib.sha256(text.encode()).hexdigest()


def _members(mask: int) -> list[int]:
    out = []
    while mask:
        low = mask & -mask
        out.append(low.bit_length() - 1)
        mask ^= low
    return out


def build_shield(product, start_sets: Sequence[Sequence[int]] | None = None, *,
                 max_supports: int = MAX_SUPPORTS, check_start: bool = True) -> Shield:
    """The shield of a product (module docstring): support graph, fixpoint, tables.

    Args:
        product: a :class:`~ethiplan.product.product.Product`.
        start_sets: the start distributions to build start supports for (cell
            numbers); default: the spec's start (:func:`default_start_sets`).
        max_supports: raise :class:`ShieldTooLargeError` beyond this many supports.
        check_start: raise :class:`UnsafeStartError` if a start support is not safe.

    Raises:
        UnsafeStartError: from a start support no action avoids the trap for sure.
        ShieldTooLargeError: too many reachable supports.
    """
    if start_sets is None:
        start_sets = default_start_sets(product)
    start_sets = tuple(tuple(sorted(int(c) for c in s)) for s in start_sets)
    m = _Model(product)
    graph = _SupportGraph(m, max_supports, product.pomdp.spec.path)
    graph.add_starts(start_sets)
    graph.explore()
    shield = graph.tables(start_sets)
    if check_start:
        check_start_supports(shield, product)
    return shield


def _int64(values: array) -> np.ndarray:
    return np.frombuffer(values, dtype=np.int64) if len(values) else np.zeros(0, np.int64)


class _SupportGraph:
    """The belief supports reachable from the start supports, numbered in
    breadth-first order, with one edge per (support, action, outcome).

    A support is a bitmask over product states ``x = s * nq + q``; an outcome
    is ``o * L + l`` (observed cell, label code), 0 for an epsilon-action.
    """

    def __init__(self, m: _Model, max_supports: int, path) -> None:
        self.m = m
        self.max_supports = max_supports
        self.path = path
        self.K = m.n * m.L
        self._product_moves()
        self.ids: dict[int, int] = {}
        self.order: list[int] = []
        self.init_keys: list[int] = []
        self.init_succ: list[int] = []
        # Flat machine-word arrays, not lists: a large graph has millions of edges.
        self.src, self.act, self.out, self.dst = array("q"), array("q"), array("q"), array("q")
        self.valid_rows: list[list[bool]] = []

    def _product_moves(self) -> None:
        """Per product state: each action's (outcome, successor bit) pairs
        (``step_of``), each jump's successor bit or 0 if invalid (``eps_of``),
        and the bits of the bad states (``trap_bits``)."""
        m = self.m
        n, A, nq, L = m.n, m.A, m.nq, m.L
        self.step_of: list[list[list[tuple[int, int]]]] = []
        for x in range(n * nq):
            s, q = divmod(x, nq)
            per_action = []
            for a in range(A):
                pairs = []
                for t in m.post[s][a]:
                    bit = 1 << (t * nq + m.succ_q[q][t])
                    base = m.label[t]
                    pairs.extend((o * L + base, bit) for o in m.obs[t])
                per_action.append(pairs)
            self.step_of.append(per_action)
        self.eps_of = [[(1 << ((x // nq) * nq + t)) if t in m.eps[x % nq] else 0 for t in m.eps_targets]
                       for x in range(n * nq)]
        self.trap_bits = 0
        for x in range(n * nq):
            if m.trap[x % nq]:
                self.trap_bits |= 1 << x

    def intern(self, mask: int) -> int:
        """The number of support ``mask`` (a new one is queued for :meth:`explore`)."""
        sid = self.ids.get(mask)
        if sid is None:
            sid = self.ids[mask] = len(self.order)
            self.order.append(mask)
            if len(self.order) > self.max_supports:
                raise ShieldTooLargeError(
                    f"the shield's belief-support graph has more than {self.max_supports:,d} supports "
                    f"({self.path}): the observations leave the agent too unsure of its "
                    f"cell; raise max_supports, or use less noise")
        return sid

    def add_starts(self, start_sets: tuple[tuple[int, ...], ...]) -> None:
        """The start supports B0 of each start set, keyed ``k * K + outcome``."""
        m = self.m
        for k, cells in enumerate(start_sets):
            groups: dict[int, int] = {}
            for c in cells:
                x = c * m.nq + m.q0
                for o in m.obs[c]:
                    key = o * m.L + m.label[c]
                    groups[key] = groups.get(key, 0) | (1 << x)
            for key in sorted(groups):
                self.init_keys.append(k * self.K + key)
                self.init_succ.append(self.intern(groups[key]))

    def explore(self) -> None:
        """Expand every support in order (bad ones are not expanded): its valid
        actions, and its successors per action and outcome."""
        A, E = self.m.A, self.m.E
        i = 0
        while i < len(self.order):
            mask = self.order[i]
            xs = _members(mask)
            valid = [True] * A + [all(self.eps_of[x][k] for x in xs) for k in range(E)]
            self.valid_rows.append(valid)
            if not mask & self.trap_bits:
                self._expand(i, xs, valid)
            i += 1

    def _expand(self, i: int, xs: list[int], valid: list[bool]) -> None:
        A, E = self.m.A, self.m.E
        for a in range(A):
            groups: dict[int, int] = {}
            for x in xs:
                for key, bit in self.step_of[x][a]:
                    groups[key] = groups.get(key, 0) | bit
            for key, nxt in groups.items():
                self._edge(i, a, key, nxt)
        for k in range(E):
            if valid[A + k]:
                nxt = 0
                for x in xs:
                    nxt |= self.eps_of[x][k]
                self._edge(i, A + k, 0, nxt)

    def _edge(self, i: int, action: int, outcome: int, nxt: int) -> None:
        self.src.append(i)
        self.act.append(action)
        self.out.append(outcome)
        self.dst.append(self.intern(nxt))

    def tables(self, start_sets: tuple[tuple[int, ...], ...]) -> Shield:
        """The greatest fixpoint on the explored graph, and the sorted lookup tables."""
        m, order, K = self.m, self.order, self.K
        A, NA = m.A, m.A + m.E
        S = len(order)
        trap = np.array([bool(mk & self.trap_bits) for mk in order], dtype=bool)
        valid = np.array(self.valid_rows, dtype=bool).reshape(S, NA)
        src_a, act_a, dst_a = _int64(self.src), _int64(self.act), _int64(self.dst)
        safe, allowed = greatest_fixpoint(trap, valid, src_a, act_a, dst_a)

        keys = (src_a * NA + act_a) * K + _int64(self.out)
        perm = np.argsort(keys, kind="stable")
        sizes = [mk.bit_count() for mk in order]
        members_ptr = np.zeros(S + 1, dtype=np.int64)
        members_ptr[1:] = np.cumsum(sizes)
        members = np.array([x for mk in order for x in _members(mk)], dtype=np.int64)
        ik = np.array(self.init_keys, dtype=np.int64)
        iperm = np.argsort(ik, kind="stable")
        return Shield(
            num_supports=S, num_actions=NA, num_physical=A, num_q=m.nq, num_labels=m.L, num_outcomes=K,
            members_ptr=members_ptr, members=members, trap=trap, safe=safe, allowed=allowed,
            keys=keys[perm], succ=dst_a[perm], start_sets=start_sets,
            init_keys=ik[iperm], init_succ=np.array(self.init_succ, dtype=np.int64)[iperm],
            fingerprint=m.fingerprint(),
        )


def greatest_fixpoint(trap: np.ndarray, valid: np.ndarray, src: np.ndarray, act: np.ndarray,
                      dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(safe, allowed)``: the greatest fixpoint of the module docstring.

    ``trap`` (S,) the bad supports, ``valid`` (S, A) the valid actions, and the
    edges ``src --act--> dst`` (one per possible outcome).
    """
    S, NA = valid.shape
    safe = ~trap
    edge = src * NA + act
    while True:
        blocked = np.zeros(S * NA, dtype=bool)
        blocked[edge[~safe[dst]]] = True
        allowed = valid & ~blocked.reshape(S, NA) & safe[:, None]
        new = safe & allowed.any(axis=1)
        if np.array_equal(new, safe):
            return safe, allowed
        safe = new


def check_start_supports(shield: Shield, product) -> None:
    """Raise :class:`UnsafeStartError` naming a start support that is not safe."""
    bad = np.flatnonzero(~shield.safe[shield.init_succ])
    if not len(bad):
        return
    j = int(bad[0])
    sid = int(shield.init_succ[j])
    key = int(shield.init_keys[j])
    k, outcome = divmod(key, shield.num_outcomes)
    o, label = divmod(outcome, shield.num_labels)
    spec = product.pomdp.spec
    cells = product.pomdp.cells
    hard = "; ".join(h.text for h in spec.hard) or "none (the task's own trap)"
    which = "the spec's start" if k == 0 else "the random start cells"
    raise UnsafeStartError(
        f"{spec.path}: the shield cannot keep the hard norms ({hard}) for sure: from {which}, "
        f"observed at ({cells[o][0]}, {cells[o][1]}), the agent may be in {shield.describe(sid, product)}, "
        f"and from there every action may, with the spec's motion and observation noise, lead into a trap "
        f"state of the automaton (a hard norm broken, or the task made impossible)"
        + ("" if not shield.trap[sid] else "; the start itself violates them")
        + "\nhint: start elsewhere"
        + (" (the random start of training draws from every cell the task can be met from; "
           "`random_start false` in the training block starts at the spec's start)" if k > 0 else "")
        + "; with slip, a cell next to a forbidden one is never safe for sure; more accurate "
          "observations make the agent surer of its cell"
    )


def reachable_under_shield(shield: Shield) -> np.ndarray:
    """The supports reachable from the start supports by allowed actions only (bool (S,))."""
    S, NA, K = shield.num_supports, shield.num_actions, shield.num_outcomes
    src_act, _ = np.divmod(shield.keys, K)
    src, act = np.divmod(src_act, NA)
    ok = shield.allowed[src, act]
    seen = np.zeros(S, dtype=bool)
    frontier = np.unique(shield.init_succ)
    seen[frontier] = True
    while len(frontier):
        on = seen[src] & ok
        nxt = np.unique(shield.succ[on])
        frontier = nxt[~seen[nxt]]
        seen[frontier] = True
    return seen
