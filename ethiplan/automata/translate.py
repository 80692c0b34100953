"""LTL -> LDGBA (the paper's Definition 2), by the Master Theorem construction.

The construction is the limit-deterministic one of Esparza, Křetínský and
Sickert, "A unified translation of linear temporal logic to ω-automata",
J. ACM 67(6), 2020 (Sections 4-6; the LICS 2018 paper "One theorem to rule
them all" states the Master Theorem), the successor of Sickert, Esparza,
Jaax and Křetínský, "Limit-deterministic Büchi automata for linear temporal
logic", CAV 2016, as implemented by Owl's ``ltl2ldgba``:

* **Initial component Q_N** (deterministic): states are formulas up to
  propositional equivalence, the initial one is φ, and reading a letter σ
  goes to ``af(ψ, σ)``, the "after" function (F ψ = af(ψ) ∨ F ψ, ...).
  Temporal subformulas are Boolean variables of a BDD, so equal states are
  one BDD node.
* **Epsilon-jumps** from every state ψ guess X ⊆ μ(ψ) (its F/U/M
  subformulas that hold infinitely often) and Y ⊆ ν(ψ) (its G/R/W
  subformulas that eventually hold forever). By the Master Theorem, a word
  w satisfies φ iff for some such guess and some position i:
  ``w_i ⊨ af(φ, w_0..i)[X]_ν ∧ ⋀_{ψ∈Y} G ψ[X]_ν`` (a safety formula) and
  ``w ⊨ G F ψ[Y]_μ`` for every ψ ∈ X (each a co-safety formula).
* **Accepting components Q_D** (deterministic): a state is (S, θ_1..θ_k):
  S tracks the safety formula by af (false = the trap); θ_j tracks
  ``G F χ_j`` with χ_j = ψ_j[Y]_μ: read ``θ' = af(θ_j, σ)``; if θ' is true the
  transition is in acceptance set j and θ_j restarts as χ_j, otherwise it
  becomes ``θ' ∨ χ_j`` (an instance starts at every position, so one stuck
  instance cannot hide later ones). Components with fewer than f trackers
  put the remaining sets on every transition not entering the trap.

* **Breakpoint variant** (Y-only; our own variant, derived from the Master
  Theorem's [Y]_μ lemma, not a construction published as such): guess
  only Y; the target checks that the co-safety formula ``ψ[Y]_μ`` eventually
  holds and that ``G χ_j`` holds from the jump on, χ_j = core(ψ_j)[Y]_μ for
  each ψ_j in Y: with a breakpoint tracker (current batch of instances /
  next batch; set j when the current batch is discharged) where χ_j is a
  co-safety formula, with the restarting G F tracker where χ_j = F ψ', and as
  part of a safety formula where χ_j has no F/U/M. Sound because, by
  induction on Y's nesting, every Y-formula then holds at every later
  position, so ψ[Y]_μ implies ψ; complete because for Y = the ν-subformulas
  that eventually hold forever, ψ implies ψ[Y]_μ at every position. It gives
  deterministic automata where the master variant needs an initial part
  (``G (a -> F b)``: 2 states). ``translate(kinds="auto")`` (the default)
  uses the master variant for safety states and the breakpoint variant
  elsewhere ("hybrid"), and, if an initial part remains, also the pure master
  variant, keeping the smaller automaton.

Equivalences used on the guesses (all plain LTL identities):
``G F (a U b) = G F b``, ``G F (a M b) = G F (a & b)``, ``G F F a = G F a``;
``G (a R b) = G b``, ``G (a W b) = G (a | b)``, ``G G a = G a``. Guesses are
pruned where the result provably has a smaller language than another one
(Y-formulas outside every X-formula only strengthen S), and empty ones are
dropped.

Post-processing (each step keeps the language; the tests check it):
unreachable states removed; empty-language states merged into one explicit
trap; epsilon-targets whose language is included in a sibling's dropped
(exact inclusion check on the deterministic part); the initial component
skipped when its jump target alone accepts the whole language (checked
exactly on the product of Q_N with that target); bisimilar states merged.

Acceptance is transition-based generalized Büchi, as ``ldgba.py`` fixes it.
"""

from __future__ import annotations

import itertools
from typing import Iterable

from ethiplan.automata import algorithms
from ethiplan.automata.algorithms import Raw
from ethiplan.automata.bdd import BDD, FALSE_NODE, TRUE_NODE, Node
from ethiplan.automata.ldgba import LDGBA
from ethiplan.errors import EthiplanError
from ethiplan.ltl import formula as fm
from ethiplan.ltl.formula import (
    ALWAYS, AND, AP_OP, EVENTUALLY, FALSE_OP, NEXT, NOT, OR, RELEASE, STRONG_RELEASE,
    TRUE_OP, UNTIL, WEAK_UNTIL, Formula, atomic_propositions,
)
from ethiplan.ltl.parse import parse_ltl
from ethiplan.ltl.simplify import is_suffix_invariant, simplify

MU = frozenset({EVENTUALLY, UNTIL, STRONG_RELEASE})
NU = frozenset({ALWAYS, RELEASE, WEAK_UNTIL})

# Guard against formulas whose guesses explode (2^(|mu|+|nu|) per state).
MAX_GUESS_BITS = 12


class TranslationError(EthiplanError):
    """A formula is beyond what the translator handles (too many propositions or guesses)."""


def _nu_sub(f: Formula, xs: frozenset[Formula], memo: dict) -> Formula:
    """f[X]_ν: μ-subformulas in X weakened to their ν-duals, the others false."""
    k = (f, xs)
    r = memo.get(k)
    if r is not None:
        return r
    op = f.op
    if not f.args or (op == NOT):
        r = f
    elif op in (AND, OR):
        r = fm.rebuild(f, [_nu_sub(a, xs, memo) for a in f.args])
    elif op == EVENTUALLY:
        r = fm.TRUE if f in xs else fm.FALSE
    elif op == UNTIL:
        r = fm.W(*(_nu_sub(a, xs, memo) for a in f.args)) if f in xs else fm.FALSE
    elif op == STRONG_RELEASE:
        r = fm.R(*(_nu_sub(a, xs, memo) for a in f.args)) if f in xs else fm.FALSE
    else:  # X, G, R, W
        r = fm.rebuild(f, [_nu_sub(a, xs, memo) for a in f.args])
    memo[k] = r
    return r


def _mu_sub(f: Formula, ys: frozenset[Formula], memo: dict) -> Formula:
    """f[Y]_μ: ν-subformulas in Y become true, the others their μ-strengthening."""
    k = (f, ys)
    r = memo.get(k)
    if r is not None:
        return r
    op = f.op
    if not f.args or (op == NOT):
        r = f
    elif op in (AND, OR):
        r = fm.rebuild(f, [_mu_sub(a, ys, memo) for a in f.args])
    elif op == ALWAYS:
        r = fm.TRUE if f in ys else fm.FALSE
    elif op == WEAK_UNTIL:
        r = fm.TRUE if f in ys else fm.U(*(_mu_sub(a, ys, memo) for a in f.args))
    elif op == RELEASE:
        r = fm.TRUE if f in ys else fm.M(*(_mu_sub(a, ys, memo) for a in f.args))
    else:  # X, F, U, M
        r = fm.rebuild(f, [_mu_sub(a, ys, memo) for a in f.args])
    memo[k] = r
    return r


def _gf_core(f: Formula) -> Formula:
    """χ with G F f = G F χ for a μ-formula f."""
    if f.op == EVENTUALLY:
        return f.args[0]
    if f.op == UNTIL:
        return f.args[1]
    return fm.And(*f.args)  # M


def _g_core(f: Formula) -> Formula:
    """χ with G f = G χ for a ν-formula f."""
    if f.op == ALWAYS:
        return f.args[0]
    if f.op == RELEASE:
        return f.args[1]
    return fm.Or(*f.args)  # W


def _subsets(items: list) -> Iterable[tuple]:
    for r in range(len(items) + 1):
        yield from itertools.combinations(items, r)


class _Translator:
    def __init__(self, phi: Formula, aps: tuple[str, ...],
                 kinds: tuple[str, ...] = ("master", "breakpoint")) -> None:
        self.phi = phi
        self.kinds = kinds
        self.aps = aps
        self.bit = {name: i for i, name in enumerate(aps)}
        self.num_letters = 1 << len(aps)
        self.bdd = BDD()
        self.atoms: list[Formula] = []
        self.index: dict[Formula, int] = {}
        self._bdd_of: dict[Formula, Node] = {}
        self._af_atom: list[dict[int, Node]] = [dict() for _ in range(self.num_letters)]
        self._af_formula: list[dict[Formula, Node]] = [dict() for _ in range(self.num_letters)]
        self._af_node: list[dict[Node, Node]] = [dict() for _ in range(self.num_letters)]
        self._nu_memo: dict = {}
        self._mu_memo: dict = {}
        self._sub_memo: dict = {}
        self._mu_atoms: dict[int, frozenset[Formula]] = {}
        self._nu_in_atom: dict[int, bool] = {}
        self._mu_atom_memo: dict[tuple[int, frozenset[Formula]], Node] = {}
        self._nu_atom_memo: dict[tuple[int, frozenset[Formula]], Node] = {}

    # --- formulas as BDDs over temporal atoms ---------------------------------
    def bdd_of(self, f: Formula) -> Node:
        r = self._bdd_of.get(f)
        if r is not None:
            return r
        b = self.bdd
        op = f.op
        if op == TRUE_OP:
            r = TRUE_NODE
        elif op == FALSE_OP:
            r = FALSE_NODE
        elif op == AND:
            r = TRUE_NODE
            for a in f.args:
                r = b.and_(r, self.bdd_of(a))
        elif op == OR:
            r = FALSE_NODE
            for a in f.args:
                r = b.or_(r, self.bdd_of(a))
        elif op == NOT:
            r = b.not_(self.bdd_of(f.args[0]))
        else:  # a proposition or a temporal formula: a variable
            i = self.index.get(f)
            if i is None:
                i = self.index[f] = len(self.atoms)
                self.atoms.append(f)
            r = b.variable(i)
        self._bdd_of[f] = r
        return r

    def formula_of(self, node: Node) -> Formula:
        """A readable formula for a BDD node (a sum of cubes; temporal atoms occur
        only positively in NNF, so their negative literals are dropped)."""
        cubes = []
        for path in self.bdd.cubes(node):
            lits = []
            for v, val in path:
                a = self.atoms[v]
                if a.op == AP_OP:
                    lits.append(a if val else fm.Not(a))
                elif val:
                    lits.append(a)
            cubes.append(frozenset(lits))
        cubes = [c for c in cubes if not any(d < c for d in cubes)]
        return simplify(fm.Or(*(fm.And(*sorted(c)) for c in set(cubes))))

    def name(self, key: tuple) -> str:
        """A state's description: its formula (Q_N); the safety formula and the
        G F trackers (Q_D); names are made only for the states that are kept."""
        if key[0] == "N":
            return str(self.formula_of(key[1]))
        if key[0] == "D":
            parts = [str(self.formula_of(key[1]))]
            parts += [f"GF[{self.formula_of(th)}]" for th in key[2]]
            return " ; ".join(parts)
        if key[0] == "B":
            parts = [f"reach[{self.formula_of(key[1])}]"] if key[1] != TRUE_NODE else []
            parts += [str(self.formula_of(key[2]))] if key[2] != TRUE_NODE or not parts else []
            for st in key[3]:
                if isinstance(st, tuple):
                    parts.append(f"G[{self.formula_of(st[0])} / {self.formula_of(st[1])}]")
                else:
                    parts.append(f"GF[{self.formula_of(st)}]")
            return " ; ".join(parts)
        return "false"

    # --- the after function ---------------------------------------------------
    def af_formula(self, f: Formula, letter: int) -> Node:
        memo = self._af_formula[letter]
        r = memo.get(f)
        if r is not None:
            return r
        b = self.bdd
        op = f.op
        if op == TRUE_OP:
            r = TRUE_NODE
        elif op == FALSE_OP:
            r = FALSE_NODE
        elif op == AP_OP:
            r = TRUE_NODE if letter >> self.bit[f.name] & 1 else FALSE_NODE
        elif op == NOT:
            r = b.not_(self.af_formula(f.args[0], letter))
        elif op == AND:
            r = TRUE_NODE
            for a in f.args:
                r = b.and_(r, self.af_formula(a, letter))
        elif op == OR:
            r = FALSE_NODE
            for a in f.args:
                r = b.or_(r, self.af_formula(a, letter))
        elif op == NEXT:
            r = self.bdd_of(f.args[0])
        elif op == EVENTUALLY:
            r = b.or_(self.af_formula(f.args[0], letter), self.bdd_of(f))
        elif op == ALWAYS:
            r = b.and_(self.af_formula(f.args[0], letter), self.bdd_of(f))
        elif op in (UNTIL, WEAK_UNTIL):
            x, y = f.args
            r = b.or_(self.af_formula(y, letter), b.and_(self.af_formula(x, letter), self.bdd_of(f)))
        elif op in (RELEASE, STRONG_RELEASE):
            x, y = f.args
            r = b.and_(self.af_formula(y, letter), b.or_(self.af_formula(x, letter), self.bdd_of(f)))
        else:
            raise AssertionError(f"af: not in NNF: {op}")
        memo[f] = r
        return r

    def af(self, node: Node, letter: int) -> Node:
        atoms, memo = self.atoms, self._af_atom[letter]

        def sub(v: int) -> Node:
            r = memo.get(v)
            if r is None:
                r = memo[v] = self.af_formula(atoms[v], letter)
            return r

        return self.bdd.compose(node, sub, self._af_node[letter])

    def is_cosafety(self, node: Node) -> bool:
        """Whether the state is a μ-formula (no G, R, W anywhere in it)."""
        return not any(self._has_nu(v) for v in self.bdd.support(node))

    def has_mu(self, node: Node) -> bool:
        """Whether the state has an F, U or M subformula."""
        return any(self._mu_of(v) for v in self.bdd.support(node))

    def _has_nu(self, v: int) -> bool:
        r = self._nu_in_atom.get(v)
        if r is None:
            r = self._nu_in_atom[v] = any(g.op in NU for g in self.atoms[v].subformulas())
        return r

    # --- guesses ----------------------------------------------------------------
    def _mu_of(self, v: int) -> frozenset[Formula]:
        r = self._mu_atoms.get(v)
        if r is None:
            r = self._mu_atoms[v] = frozenset(g for g in self.atoms[v].subformulas() if g.op in MU)
        return r

    def _nu_atom(self, v: int, xs: frozenset[Formula]) -> Node:
        # atom[X]_nu depends on X only through the atom's own mu-subformulas
        key = (v, xs & self._mu_of(v))
        r = self._nu_atom_memo.get(key)
        if r is None:
            r = self._nu_atom_memo[key] = self.bdd_of(simplify(_nu_sub(self.atoms[v], key[1], self._nu_memo)))
        return r

    def nu_node(self, node: Node, xs: frozenset[Formula]) -> Node:
        return self.bdd.compose(node, lambda v: self._nu_atom(v, xs),
                                self._sub_memo.setdefault(("nu", xs), {}))

    def jumps(self, node: Node) -> list[tuple[Node, tuple[Node, ...]]]:
        """The non-dominated accepting-component entries (S, χ_1..χ_k) of a state."""
        b = self.bdd
        subs: set[Formula] = set()
        for v in b.support(node):
            subs.update(self.atoms[v].subformulas())
        mus = sorted(g for g in subs if g.op in MU)
        nus = sorted(g for g in subs if g.op in NU)
        if len(mus) > MAX_GUESS_BITS:
            raise TranslationError(
                f"translate: {len(mus)} F/U/M subformulas in one state is more than "
                f"{MAX_GUESS_BITS}; simplify the formula")
        inside = {m: set(m.subformulas()) for m in mus}
        found: set[tuple[Node, frozenset[Node]]] = set()
        for xt in _subsets(mus):
            xs = frozenset(xt)
            base = self.nu_node(node, xs)
            if base == FALSE_NODE:
                continue
            relevant = [n for n in nus if any(n in inside[m] for m in xt)]
            if len(relevant) + len(xt) > MAX_GUESS_BITS:
                raise TranslationError(
                    f"translate: {len(relevant) + len(xt)} nested guesses in one state is more "
                    f"than {MAX_GUESS_BITS}; simplify the formula")
            for yt in _subsets(relevant):
                ys = frozenset(yt)
                s = base
                for psi in yt:
                    g = simplify(fm.G(_nu_sub(_g_core(psi), xs, self._nu_memo)))
                    s = b.and_(s, self.bdd_of(g))
                    if s == FALSE_NODE:
                        break
                if s == FALSE_NODE:
                    continue
                chis: set[Node] = set()
                for m in xt:
                    chi = self.bdd_of(simplify(_mu_sub(_gf_core(m), ys, self._mu_memo)))
                    if chi == FALSE_NODE:
                        break
                    if chi != TRUE_NODE:
                        chis.add(chi)
                else:
                    found.add((s, frozenset(chis)))
        return self._pareto(found)

    def _pareto(self, found: set[tuple[Node, frozenset[Node]]]) -> list[tuple[Node, tuple[Node, ...]]]:
        b = self.bdd
        # (S1, C1) accepts a subset of (S2, C2)'s words when S1 implies S2 and each
        # chi2 in C2 is implied by some chi1 in C1 (G F chi1 implies G F chi2, and
        # G chi1 implies G chi2). Of two that dominate each other, the first stays.
        cands = sorted(found, key=lambda c: (len(c[1]), c[0], sorted(c[1])))

        def tracker_implies(x, y) -> bool:
            if isinstance(x, tuple):  # (kind, node): only trackers of one kind compare
                return x[0] == y[0] and (x[1] == y[1] or b.implies(x[1], y[1]))
            return x == y or b.implies(x, y)

        def covers(c1: frozenset, c2: frozenset) -> bool:
            return all(any(tracker_implies(x, y) for x in c1) for y in c2)

        def imp(s1, s2) -> bool:  # a node, or a tuple of nodes compared part by part
            if isinstance(s1, tuple):
                return all(b.implies(x, y) for x, y in zip(s1, s2))
            return b.implies(s1, s2)

        keep: list[tuple[Node, frozenset[Node]]] = []
        for i, (s1, c1) in enumerate(cands):
            dominated = False
            for j, (s2, c2) in enumerate(cands):
                if i == j or not imp(s1, s2) or not covers(c1, c2):
                    continue
                mutual = imp(s2, s1) and covers(c2, c1)
                if not mutual or j < i:
                    dominated = True
                    break
            if not dominated:
                keep.append((s1, c1))
        return [(s1, tuple(sorted(c1))) for s1, c1 in keep]

    def _mu_atom(self, v: int, ys: frozenset[Formula]) -> Node:
        key = (v, ys)
        r = self._mu_atom_memo.get(key)
        if r is None:
            r = self._mu_atom_memo[key] = self.bdd_of(simplify(_mu_sub(self.atoms[v], ys, self._mu_memo)))
        return r

    def breakpoint_jumps(self, node: Node) -> list[tuple[Node, tuple[Node, ...]]]:
        """Entries (θ, χ_1..χ_k) of the Y-only variant: guess Y ⊆ ν(ψ); accept iff the
        co-safety formula θ = ψ[Y]_μ eventually holds and, for each ψ_j in Y,
        G χ_j with χ_j = core(ψ_j)[Y]_μ holds from the jump on (a breakpoint tracker).

        Sound: by induction on Y's nesting, every Y-formula then holds at every
        later position, so θ implies ψ there. Complete: for Y the ν-subformulas
        that eventually hold forever and a jump after they stabilise, ψ implies
        ψ[Y]_μ and each χ_j holds at every later position (the argument of the
        Master Theorem's Lemma for [Y]_μ).
        """
        b = self.bdd
        subs: set[Formula] = set()
        for v in b.support(node):
            subs.update(self.atoms[v].subformulas())
        nus = sorted(g for g in subs if g.op in NU)
        if len(nus) > MAX_GUESS_BITS:
            raise TranslationError(
                f"translate: {len(nus)} G/R/W subformulas in one state is more than "
                f"{MAX_GUESS_BITS}; simplify the formula")
        found: set[tuple[Node, frozenset[Node]]] = set()
        for yt in _subsets(nus):
            ys = frozenset(yt)
            theta = b.compose(node, lambda v: self._mu_atom(v, ys), self._sub_memo.setdefault(("mu", ys), {}))
            if theta == FALSE_NODE:
                continue
            chis: set[Node] = set()
            safe = TRUE_NODE
            for psi in yt:
                chi_f = simplify(_mu_sub(_g_core(psi), ys, self._mu_memo))
                chi = self.bdd_of(chi_f)
                if chi == FALSE_NODE:
                    break
                if chi == TRUE_NODE:
                    continue
                if chi_f.op == EVENTUALLY:  # G F psi: the restarting tracker of the master variant
                    chis.add(("gf", self.bdd_of(chi_f.args[0])))
                elif self.has_mu(chi):
                    chis.add(("bp", chi))
                else:  # G chi is a safety formula: af tracks it, no acceptance set needed
                    safe = b.and_(safe, self.bdd_of(simplify(fm.G(chi_f))))
            else:
                if safe != FALSE_NODE:
                    found.add(((theta, safe), frozenset(chis)))
        return self._pareto(found)

    # --- the automaton ------------------------------------------------------------
    def build(self, max_states: int | None = None) -> Raw:
        """The raw LDGBA of phi, explored breadth-first from its initial state.

        States are keyed by what they track: ``("trap",)``, ``("N", node)`` in
        Q_N, and in Q_D ``("D", S, chis, thetas)`` (master variant) or
        ``("B", theta, safe, chis, trackers)`` (breakpoint variant). Each is
        expanded once; then every component's marks are padded to the common
        number of acceptance sets.
        """
        g = _Exploration(self.num_letters, max_states)
        raw = g.raw
        raw.trap = g.state(("trap",), True)
        raw.initial = g.state(("N", self.bdd_of(self.phi)), False)
        invariant = is_suffix_invariant(self.phi)
        head = 0
        while head < len(g.queue):
            key = g.queue[head]
            q = g.ids[key]
            head += 1
            if key[0] == "trap":
                self._expand_trap(g, q)
            elif key[0] == "N":
                self._expand_initial(g, q, key[1], invariant)
            elif key[0] == "B":
                self._expand_breakpoint(g, q, key)
            else:
                self._expand_master(g, q, key)
        g.pad_marks()
        return raw

    def _expand_trap(self, g: "_Exploration", q: int) -> None:
        raw = g.raw
        raw.succ[q] = [raw.trap] * self.num_letters
        raw.marks[q] = [0] * self.num_letters
        raw.names[q] = ("false",)
        g.own_sets[q] = 0

    def _expand_initial(self, g: "_Exploration", q: int, node: Node, invariant: bool) -> None:
        """A Q_N state: a letter move by af to each successor formula, then its jumps."""
        raw, nl = g.raw, self.num_letters
        raw.names[q] = ("N", node)
        if q == raw.initial and invariant:
            # phi holds at a position iff at every later one, so jumping from
            # phi itself at any time is sound and complete: Q_N is one state
            raw.succ[q] = [q] * nl
            raw.marks[q] = [0] * nl
        for letter in range(nl if not raw.succ[q] else 0):
            t = self.af(node, letter)
            raw.succ[q].append(raw.trap if t == FALSE_NODE else g.state(("N", t), False))
            raw.marks[q].append(0)
        if self.is_cosafety(node):
            # a mu-formula holds iff af reaches true: letter moves find it, no jump needed
            return
        raw.epsilon[q] = self._jump_targets(g, node)

    def _jump_targets(self, g: "_Exploration", node: Node) -> list[int]:
        """The Q_D states a Q_N state jumps to, one per guess of the chosen kinds."""
        targets = []
        kinds = self.kinds
        if "hybrid" in kinds:
            # a safety state (no F/U/M) has one exact master target, S = itself;
            # elsewhere the breakpoint variant is usually smaller
            kinds = ("master",) if not self.has_mu(node) else ("breakpoint",)
        if "master" in kinds:
            targets += [g.state(("D", s, chis, chis), True) for s, chis in self.jumps(node)]
        if "breakpoint" in kinds:
            targets += [g.state(("B", th, sf, chis,
                                 tuple(c if k == "gf" else (c, TRUE_NODE) for k, c in chis)), True)
                        for (th, sf), chis in self.breakpoint_jumps(node)]
        return targets

    def _expand_breakpoint(self, g: "_Exploration", q: int, key: tuple) -> None:
        """A breakpoint-variant Q_D state: theta and the safety part by af, each
        tracker by its rule; marks only once theta has been met."""
        raw = g.raw
        _, theta, safe, chis, pairs = key
        g.own_sets[q] = len(chis)
        raw.names[q] = ("B", theta, safe, pairs)
        for letter in range(self.num_letters):
            t0 = self.af(theta, letter)
            sf = self.af(safe, letter)
            if t0 == FALSE_NODE or sf == FALSE_NODE:
                g.to_trap(q, letter)
                continue
            step = self._step_trackers(chis, pairs, letter)
            if step is None:
                g.to_trap(q, letter)
                continue
            mark, new = step
            if t0 != TRUE_NODE:  # marks count only once theta has been met
                mark = 0
                g.gated.add((q, letter))
            raw.succ[q].append(g.state(("B", t0, sf, chis, tuple(new)), True))
            raw.marks[q].append(mark)

    def _step_trackers(self, chis: tuple, pairs: tuple, letter: int) -> tuple[int, list] | None:
        """(marks, next trackers) of a breakpoint state's trackers on ``letter``;
        None when a breakpoint tracker fails (the move goes to the trap)."""
        mark, new = 0, []
        for j, ((kind, chi), st) in enumerate(zip(chis, pairs)):
            if kind == "gf":
                t, met = self._step_gf(st, chi, letter)
                mark |= met << j
                new.append(t)
                continue
            cur, nxt = st
            t1 = self.af(cur, letter)
            t2 = self.bdd.and_(self.af(nxt, letter), chi)
            if t1 == FALSE_NODE or t2 == FALSE_NODE:
                return None
            if t1 == TRUE_NODE:  # the current batch of instances is done
                mark |= 1 << j
                t1, t2 = t2, TRUE_NODE
            new.append((t1, t2))
        return mark, new

    def _step_gf(self, theta: Node, chi: Node, letter: int) -> tuple[Node, bool]:
        """A G F chi tracker on ``letter``: (next tracker, whether an instance was met).

        Once theta is met the tracker restarts as chi; otherwise a new instance
        starts beside the pending ones (theta' | chi).
        """
        t = self.af(theta, letter)
        return (chi, True) if t == TRUE_NODE else (self.bdd.or_(t, chi), False)

    def _expand_master(self, g: "_Exploration", q: int, key: tuple) -> None:
        """A master-variant Q_D state: S by af, each G F tracker restarting once met."""
        raw = g.raw
        _, s, chis, thetas = key
        g.own_sets[q] = len(chis)
        raw.names[q] = ("D", s, thetas)
        for letter in range(self.num_letters):
            s2 = self.af(s, letter)
            if s2 == FALSE_NODE:
                raw.succ[q].append(raw.trap)
                raw.marks[q].append(0)
                continue
            mark = 0
            new = []
            for j, (chi, th) in enumerate(zip(chis, thetas)):
                t, met = self._step_gf(th, chi, letter)
                mark |= met << j
                new.append(t)
            raw.succ[q].append(g.state(("D", s2, chis, tuple(new)), True))
            raw.marks[q].append(mark)


class _Exploration:
    """The automaton under construction: numbers states by key, queues the new ones."""

    def __init__(self, num_letters: int, max_states: int | None) -> None:
        self.raw = Raw(num_letters, 0)
        self.max_states = max_states
        self.ids: dict[object, int] = {}
        self.queue: list[object] = []
        self.own_sets: dict[int, int] = {}  # acceptance sets of each state's own component
        self.gated: set[tuple[int, int]] = set()  # transitions that get no padding marks

    def state(self, key: tuple, det: bool) -> int:
        """The number of the state ``key`` (a new state is queued for expansion)."""
        raw = self.raw
        if key[0] == "N" and key[1] == TRUE_NODE:  # accepts everything: a Q_D state
            key, det = ("D", TRUE_NODE, (), ()), True
        i = self.ids.get(key)
        if i is None:
            if self.max_states is not None and raw.n >= self.max_states:
                raise _TooLarge()
            i = self.ids[key] = raw.n
            raw.succ.append([])
            raw.marks.append([])
            raw.epsilon.append([])
            raw.is_det.append(det)
            raw.names.append("")
            self.queue.append(key)
        return i

    def to_trap(self, q: int, letter: int) -> None:
        """q's move on ``letter`` enters the trap (and gets no padding marks)."""
        self.raw.succ[q].append(self.raw.trap)
        self.raw.marks[q].append(0)
        self.gated.add((q, letter))

    def pad_marks(self) -> None:
        """Components with fewer than f sets carry the others on every move not
        entering the trap (nor gated), so all share f acceptance sets."""
        raw = self.raw
        f = max([1] + list(self.own_sets.values()))
        full = (1 << f) - 1
        raw.num_sets = f
        for q, k in self.own_sets.items():
            pad = full & ~((1 << k) - 1)
            if q == raw.trap or not pad:
                continue
            raw.marks[q] = [m | pad if raw.succ[q][l] != raw.trap and (q, l) not in self.gated else m
                            for l, m in enumerate(raw.marks[q])]


def _merge_empty(raw: Raw) -> Raw:
    good = algorithms.nonempty_states(raw)
    block = [raw.trap if not good[q] else q for q in range(raw.n)]
    for q in range(raw.n):
        raw.epsilon[q] = [t for t in raw.epsilon[q] if good[t]]
        if not good[q]:
            raw.succ[q] = [raw.trap] * raw.num_letters
            raw.marks[q] = [0] * raw.num_letters
            raw.epsilon[q] = []
        else:
            for l, t in enumerate(raw.succ[q]):
                if not good[t]:
                    raw.succ[q][l] = raw.trap
                    raw.marks[q][l] = 0
    if not good[raw.initial]:
        raw.initial = raw.trap
    return algorithms.quotient(raw, block)


def _prune_jumps(raw: Raw, inc: algorithms.Inclusion) -> None:
    for q in range(raw.n):
        targets = raw.epsilon[q]
        if len(targets) < 2:
            continue
        kept: list[int] = []
        for i, t in enumerate(targets):
            others = kept + targets[i + 1:]
            if not any(inc(t, o) for o in others):
                kept.append(t)
        raw.epsilon[q] = kept


def _included_from(raw: Raw, inc: algorithms.Inclusion, q: int, t: int) -> bool:
    """Whether L(q) is a subset of L(t), for q in Q_N and t in Q_D: walk the pairs
    (q', d) that q and t reach on the same word; every jump target of a Q_N
    state q' and every Q_D state q' reached by a letter must be included in d."""
    seen = {(q, t)}
    stack = [(q, t)]
    while stack:
        p, d = stack.pop()
        if raw.is_det[p]:
            if not inc(p, d):
                return False
            continue
        for t2 in raw.epsilon[p]:
            if not inc(t2, d):
                return False
        for l in range(raw.num_letters):
            nxt = (raw.succ[p][l], raw.succ[d][l])
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return True


def _replace_by_jump_targets(raw: Raw, inc: algorithms.Inclusion) -> bool:
    """Replace each Q_N state q by a jump target t with L(t) = L(q) (t is a jump
    target, so L(t) is a subset; the walk checks the converse). With q0 this
    skips the initial component: the automaton is deterministic from the start."""
    changed = False
    live = set(algorithms.reachable(raw))
    for q in algorithms.reachable(raw):
        if raw.is_det[q] or q not in live:
            continue
        for t in raw.epsilon[q]:
            if _included_from(raw, inc, q, t):
                for p in range(raw.n):
                    raw.succ[p] = [t if x == q else x for x in raw.succ[p]]
                if raw.initial == q:
                    raw.initial = t
                raw.epsilon[q] = []
                changed = True
                live = set(algorithms.reachable(raw))
                break
    return changed


def _determinise_tail(raw: Raw) -> None:
    """Move into Q_D the Q_N states without jumps whose successors all lie in Q_D
    or in that set (the greatest such set): their transitions carry no mark, so
    staying there forever still rejects, as it did in Q_N."""
    cand = {q for q in range(raw.n) if not raw.is_det[q] and not raw.epsilon[q]}
    while True:
        bad = {q for q in cand if any(not raw.is_det[t] and t not in cand for t in raw.succ[q])}
        if not bad:
            break
        cand -= bad
    for q in cand:
        raw.is_det[q] = True


def _minimise(raw: Raw) -> Raw:
    return algorithms.quotient(raw, algorithms.bisimulation_blocks(raw))


def _finish(raw: Raw, aps: tuple[str, ...], text: str, namer) -> LDGBA:
    order = algorithms.reachable(raw)
    has_trap = raw.trap in order
    # Renumber: breadth-first from the initial state, the trap last.
    order = [q for q in order if q != raw.trap] + ([raw.trap] if has_trap else [])
    new = {q: i for i, q in enumerate(order)}
    det = frozenset(new[q] for q in order if raw.is_det[q])
    return LDGBA(
        aps=aps,
        initial=new[raw.initial],
        deterministic=det,
        succ=tuple(tuple(new[t] for t in raw.succ[q]) for q in order),
        marks=tuple(tuple(raw.marks[q]) for q in order),
        epsilon=tuple(tuple(new[t] for t in raw.epsilon[q]) for q in order),
        num_sets=raw.num_sets,
        trap=frozenset({new[raw.trap]}) if has_trap else frozenset(),
        names=tuple(namer(raw.names[q]) for q in order),
        formula=text,
    )


MAX_APS = 10
# Product states the inclusion checks may explore in one translation (about 0.1 s).
INCLUSION_BUDGET = 20000


def translate(formula: Formula | str, kinds: str | tuple[str, ...] = "auto") -> LDGBA:
    """Translate an LTL formula into an LDGBA (Definition 2; see the module docstring).

    Args:
        formula: a formula, or its text in Spot's syntax.
        kinds: which jump targets to build: ``("master",)`` (the Master Theorem's
            safety + G F components), ``("breakpoint",)`` (the Y-only variant:
            co-safety + breakpoint trackers), ``("hybrid",)`` (master for safety
            states, breakpoint elsewhere), or ``"auto"``: hybrid, and if the result
            still has an initial part, also master, keeping the smaller.

    Raises:
        LtlSyntaxError: the text does not parse.
        TranslationError: too many propositions (more than 10) or guesses.
    """
    f = parse_ltl(formula) if isinstance(formula, str) else formula
    kinds = (kinds,) if isinstance(kinds, str) else tuple(kinds)
    unknown = set(kinds) - {"auto", "master", "breakpoint", "hybrid"}
    if unknown or not kinds:
        raise ValueError(f"translate: unknown kinds {sorted(unknown)}; use master, breakpoint, hybrid or auto")
    try:
        return _translate_kinds(f, kinds)
    except RecursionError:
        raise TranslationError("translate: the formula is nested too deeply") from None


def _translate_kinds(f: Formula, kinds: tuple[str, ...]) -> LDGBA:
    if kinds == ("auto",):
        best = _translate(f, ("hybrid",))
        if best.num_states > len(best.deterministic):
            try:  # a second opinion, abandoned if it grows much larger than the first
                other = _translate(f, ("master",), max_states=3 * best.num_states + 50)
            except (_TooLarge, TranslationError):
                return best
            if (other.num_states, other.num_epsilon) < (best.num_states, best.num_epsilon):
                best = other
        return best
    return _translate(f, kinds)


class _TooLarge(Exception):
    """The construction passed its state budget (only for the optional second try)."""


def _translate(f: Formula, kinds: tuple[str, ...], max_states: int | None = None) -> LDGBA:
    aps = tuple(sorted(atomic_propositions(f)))
    if len(aps) > MAX_APS:
        raise TranslationError(
            f"translate: {len(aps)} atomic propositions; at most {MAX_APS} are supported "
            "(the alphabet is explicit, 2^|AP| letters)")
    phi = simplify(f)
    tr = _Translator(phi, aps, kinds)
    raw = tr.build(max_states)
    raw = _merge_empty(raw)
    raw = _minimise(raw)
    inc = algorithms.Inclusion(raw, budget=INCLUSION_BUDGET)
    _prune_jumps(raw, inc)
    if _replace_by_jump_targets(raw, inc):
        raw = algorithms.quotient(raw, list(range(raw.n)))
    _determinise_tail(raw)
    raw = _minimise(raw)
    out = _finish(raw, aps, str(f), tr.name)
    out.check()
    return out
