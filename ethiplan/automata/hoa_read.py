"""Read a HOA v1 automaton (Owl, Spot, ethiplan's own export) into an :class:`LDGBA`.

Accepted input (Hanoi Omega-Automata format v1, https://adl.github.io/hoaf/):

* one automaton per file; ``/* comments */`` anywhere;
* ``Acceptance: n Inf(i)&...&Inf(j)`` (generalized Büchi, any order of the
  sets), ``Inf(i)`` (Büchi), ``t`` (every infinite run: read as one set on
  every edge, the translator's form of safety) or ``f`` (none); sets that
  the condition does not name are ignored;
* acceptance marks on states (``state-acc``: a state's marks belong to every
  edge leaving it) or on edges (``trans-acc``), or both;
* explicit labels (``[0&!1]``, ``[t]``, ``@alias``), state labels
  (``State: [0] 3``) and implicit labels (``2^|AP|`` unlabelled edges per
  state, letter ``k`` on the ``k``-th);
* several ``Start:`` lines (the run starts in any of them).

Alternation (``&`` between targets), ``Fin`` and any other acceptance are
refused with a located error.

The automaton must be limit-deterministic (semi-deterministic): there is a
set Q_D closed under successors on which it is deterministic, and every
accepting cycle lies in Q_D. :func:`to_ldgba` computes the largest such Q_D
(after dropping edges into states with an empty language), refuses with the
state that breaks the condition, and builds ethiplan's LDGBA
(:mod:`ethiplan.automata.ldgba`), whose only nondeterminism is an epsilon-jump
from Q_N into Q_D:

1. A jump ``s -> t`` (s in Q_N, t in Q_D) is recognised where every live
   edge of ``t`` is also an edge of ``s`` on the same letter. This is exactly
   how epsilon-jumps are folded into edges by Owl and by :func:`ethiplan.
   automata.hoa.to_hoa`, so their exports come back with their jumps, and
   ``t``'s marks keep paying (eq. 6).
2. An edge ``s -l-> d`` into Q_D that no such jump explains becomes a jump
   taken after the letter: the determinised initial part (a subset
   construction over Q_N) remembers ``d`` and offers the jump to it on the
   next step; where ``d`` is the only continuation the letter moves there
   directly. The mark of such an edge is dropped: it can be taken only once
   on a run (it lies on no cycle), so the language is unchanged.

States with an empty language merge into one trap (the product ends episodes
there), as the translator does.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

from ethiplan.automata.algorithms import Raw, accepting_sccs
from ethiplan.automata.ldgba import LDGBA
from ethiplan.errors import SourceLocation, SpecError
from ethiplan.graphs import strongly_connected_components

__all__ = ["HoaFormatError", "HoaAutomaton", "parse_hoa_text", "to_ldgba", "load_hoa", "conjoin"]

MAX_APS = 10
# Macro-states of the determinised initial part before the import gives up.
MAX_MACRO_STATES = 20000


class HoaFormatError(SpecError):
    """A HOA file is malformed, unsupported, or not limit-deterministic; located like a spec error."""


# --- lexing -------------------------------------------------------------------------


@dataclass(frozen=True)
class _Tok:
    kind: str  # HEADER, IDENT, STRING, INT, ALIAS, PUNCT, BODY, END, ABORT, EOF
    value: str
    line: int
    column: int
    length: int


_TOKEN = re.compile(
    r"""(?P<ws>[ \t\r\n]+)
      | (?P<comment>/\*)
      | (?P<marker>--(?:BODY|END|ABORT)--)
      | (?P<header>[A-Za-z_][A-Za-z0-9_-]*:)
      | (?P<ident>[A-Za-z_][A-Za-z0-9_-]*)
      | (?P<string>"(?:[^"\\]|\\.)*")
      | (?P<int>[0-9]+)
      | (?P<alias>@[A-Za-z0-9_-]+)
      | (?P<punct>[\[\]{}()!&|])
    """,
    re.VERBOSE,
)


def _lex(text: str, error) -> list[_Tok]:
    out: list[_Tok] = []
    pos, line, line_start = 0, 1, 0
    n = len(text)

    def advance(to: int) -> None:
        nonlocal pos, line, line_start
        chunk = text[pos:to]
        k = chunk.count("\n")
        if k:
            line += k
            line_start = pos + chunk.rfind("\n") + 1
        pos = to

    while pos < n:
        m = _TOKEN.match(text, pos)
        col = pos - line_start + 1
        if not m:
            raise error(f"unexpected character {text[pos]!r}", SourceLocation(line, col, 1))
        kind = m.lastgroup
        if kind == "comment":
            depth, i = 1, m.end()
            while depth and i < n:
                if text.startswith("/*", i):
                    depth, i = depth + 1, i + 2
                elif text.startswith("*/", i):
                    depth, i = depth - 1, i + 2
                else:
                    i += 1
            if depth:
                raise error("unterminated comment", SourceLocation(line, col, 2))
            advance(i)
            continue
        if kind != "ws":
            value = m.group(0)
            k = {"marker": {"--BODY--": "BODY", "--END--": "END", "--ABORT--": "ABORT"}.get(value),
                 "header": "HEADER", "ident": "IDENT", "string": "STRING", "int": "INT",
                 "alias": "ALIAS", "punct": "PUNCT"}[kind]
            out.append(_Tok(k, value, line, col, len(value)))
        advance(m.end())
    out.append(_Tok("EOF", "", line, pos - line_start + 1, 1))
    return out


def _unquote(s: str) -> str:
    return re.sub(r"\\(.)", r"\1", s[1:-1])


# --- the parsed automaton -------------------------------------------------------------

# A label as a tree: True/False, an AP index (int), ("!", x), ("&", x, y), ("|", x, y).
LabelExpr = object


@dataclass(frozen=True)
class HoaEdge:
    label: LabelExpr | None  # None: implicit (the edge's position gives the letter)
    target: int
    marks: tuple[int, ...]
    where: SourceLocation


@dataclass
class HoaState:
    index: int
    name: str
    marks: tuple[int, ...]
    label: LabelExpr | None
    where: SourceLocation
    edges: list[HoaEdge] = field(default_factory=list)


@dataclass
class HoaAutomaton:
    """One automaton as written: header items, states and edges, with their positions.

    Attributes:
        num_states: ``States:``.
        starts: the ``Start:`` states.
        aps: the ``AP:`` names; ``ap_where[i]`` locates the i-th name.
        inf_sets: the acceptance sets of the ``Inf`` conjunction, in order;
            ``accept_all`` / ``accept_none`` for ``t`` / ``f``.
        states: the ``State:`` blocks by index (absent ones have no edges).
    """

    path: str
    source: str
    num_states: int
    starts: list[int]
    aps: tuple[str, ...]
    ap_where: tuple[SourceLocation, ...]
    inf_sets: tuple[int, ...]
    accept_all: bool
    accept_none: bool
    properties: frozenset[str]
    name: str
    states: dict[int, HoaState]
    implicit: bool
    norm_sets: tuple[int, ...] = ()
    """``ethiplan-norm-sets:``, the sets that track hard norms (:attr:`LDGBA.norm_sets`)."""

    def error(self, message: str, where: SourceLocation | None, hint: str | None = None) -> HoaFormatError:
        return HoaFormatError(message, path=self.path, source=self.source, location=where, hint=hint)


class _Parser:
    def __init__(self, text: str, path: str) -> None:
        self.text, self.path = text, path
        self.toks = _lex(text, self.error)
        self.i = 0
        self.aliases: dict[str, LabelExpr] = {}
        self.num_aps: int | None = None

    def error(self, message: str, where: SourceLocation | _Tok | None, hint: str | None = None) -> HoaFormatError:
        if isinstance(where, _Tok):
            where = SourceLocation(where.line, where.column, where.length)
        return HoaFormatError(message, path=self.path, source=self.text, location=where, hint=hint)

    @property
    def tok(self) -> _Tok:
        return self.toks[self.i]

    def next(self) -> _Tok:
        t = self.toks[self.i]
        self.i += 1
        return t

    def describe(self, t: _Tok) -> str:
        return {"EOF": "the end of the file", "BODY": "--BODY--", "END": "--END--"}.get(t.kind, repr(t.value))

    def expect(self, kind: str, what: str, value: str | None = None) -> _Tok:
        t = self.tok
        if t.kind != kind or (value is not None and t.value != value):
            raise self.error(f"expected {what}, found {self.describe(t)}", t)
        return self.next()

    def integer(self, what: str) -> tuple[int, _Tok]:
        t = self.expect("INT", what)
        return int(t.value), t

    # labels: or > and > not/atom
    def label(self) -> LabelExpr:
        node = self._and()
        while self.tok.kind == "PUNCT" and self.tok.value == "|":
            self.next()
            node = ("|", node, self._and())
        return node

    def _and(self) -> LabelExpr:
        node = self._atom()
        while self.tok.kind == "PUNCT" and self.tok.value == "&":
            self.next()
            node = ("&", node, self._atom())
        return node

    def _atom(self) -> LabelExpr:
        t = self.next()
        if t.kind == "PUNCT" and t.value == "!":
            return ("!", self._atom())
        if t.kind == "PUNCT" and t.value == "(":
            node = self.label()
            self.expect("PUNCT", "')'", ")")
            return node
        if t.kind == "IDENT" and t.value in ("t", "f"):
            return t.value == "t"
        if t.kind == "INT":
            k = int(t.value)
            if self.num_aps is None or k >= self.num_aps:
                have = "no AP: line" if self.num_aps is None else f"{self.num_aps} APs (0..{self.num_aps - 1})"
                raise self.error(f"AP index {k} out of range", t, f"the header declares {have}")
            return k
        if t.kind == "ALIAS":
            if t.value not in self.aliases:
                known = ", ".join(self.aliases) or "none"
                raise self.error(f"unknown alias {t.value}", t, f"aliases defined before this point: {known}")
            return self.aliases[t.value]
        raise self.error(f"expected a label (t, f, an AP index, @alias, !, parentheses), found {self.describe(t)}", t)

    def acc_sig(self) -> tuple[int, ...]:
        if not (self.tok.kind == "PUNCT" and self.tok.value == "{"):
            return ()
        self.next()
        sets = []
        while self.tok.kind == "INT":
            sets.append(int(self.next().value))
        self.expect("PUNCT", "an acceptance set number or '}'", "}")
        return tuple(sets)

    def acceptance(self, count: int):
        """An acceptance condition -> ('inf', sets) | ('t',) | ('f',); anything else is refused."""

        def atom():
            t = self.next()
            if t.kind == "IDENT" and t.value in ("t", "f"):
                return (t.value,)
            if t.kind == "IDENT" and t.value in ("Inf", "Fin"):
                self.expect("PUNCT", "'('", "(")
                neg = self.tok.kind == "PUNCT" and self.tok.value == "!"
                if neg:
                    self.next()
                k, kt = self.integer("an acceptance set number")
                self.expect("PUNCT", "')'", ")")
                if k >= count:
                    raise self.error(f"acceptance set {k} out of range", kt, f"the condition declares {count} sets (0..{count - 1})")
                if t.value == "Fin" or neg:
                    raise self.error(
                        f"unsupported acceptance {t.value}({'!' if neg else ''}{k})", t,
                        "ethiplan reads Büchi and generalized Büchi (Inf(0)&...&Inf(n-1)); "
                        "e.g. Spot's 'autfilt --gba' or Owl's ltl2ldgba write those")
                return ("inf", (k,))
            if t.kind == "PUNCT" and t.value == "(":
                node = disj()
                self.expect("PUNCT", "')'", ")")
                return node
            raise self.error(f"expected an acceptance condition (t, f, Inf(n)), found {self.describe(t)}", t)

        def conj():
            node = atom()
            while self.tok.kind == "PUNCT" and self.tok.value == "&":
                self.next()
                rhs = atom()
                if node == ("f",) or rhs == ("f",):
                    node = ("f",)
                elif node == ("t",):
                    node = rhs
                elif rhs != ("t",):
                    node = ("inf", node[1] + rhs[1])
            return node

        def disj():
            node = conj()
            if self.tok.kind == "PUNCT" and self.tok.value == "|":
                raise self.error(
                    "unsupported acceptance: a disjunction", self.tok,
                    "ethiplan reads Büchi and generalized Büchi (a conjunction of Inf); "
                    "convert with Spot's 'autfilt --gba'")
            return node

        return disj()

    def parse(self) -> HoaAutomaton:
        first = self.tok
        if first.kind != "HEADER" or first.value != "HOA:":
            raise self.error("a HOA file starts with 'HOA: v1'", first)
        self.next()
        version = self.expect("IDENT", "the version 'v1'")
        if version.value != "v1":
            raise self.error(f"unsupported HOA version {version.value}", version, "ethiplan reads HOA v1")
        num_states = None
        starts: list[int] = []
        aps: tuple[str, ...] = ()
        ap_where: tuple[SourceLocation, ...] = ()
        acc = None
        acc_tok = None
        props: set[str] = set()
        name = ""
        norm_sets: list[int] = []
        seen_ap = False
        while self.tok.kind not in ("BODY", "EOF"):
            head = self.tok
            if head.kind != "HEADER":
                raise self.error(f"expected a header item (Name:) or --BODY--, found {self.describe(head)}", head)
            self.next()
            key = head.value[:-1]
            if key == "States":
                num_states, _ = self.integer("the number of states")
            elif key == "Start":
                k, kt = self.integer("a start state")
                starts.append(k)
                if self.tok.kind == "PUNCT" and self.tok.value == "&":
                    raise self.error("alternating automata are not supported (a conjunction of start states)", self.tok)
                self._check_state(k, kt, num_states)
            elif key == "AP":
                if seen_ap:
                    raise self.error("a second AP: line", head)
                seen_ap = True
                count, ct = self.integer("the number of APs")
                names, where = [], []
                while self.tok.kind == "STRING":
                    t = self.next()
                    names.append(_unquote(t.value))
                    where.append(SourceLocation(t.line, t.column, t.length))
                if len(names) != count:
                    raise self.error(f"AP: declares {count} propositions but names {len(names)}", ct)
                if len(set(names)) != len(names):
                    dup = next(x for x in names if names.count(x) > 1)
                    raise self.error(f"AP '{dup}' is listed twice", where[names.index(dup, names.index(dup) + 1)])
                if count > MAX_APS:
                    raise self.error(f"{count} atomic propositions; at most {MAX_APS} are supported", ct,
                                     "the alphabet is explicit (2^|AP| letters)")
                aps, ap_where = tuple(names), tuple(where)
                self.num_aps = count
            elif key == "Alias":
                at = self.expect("ALIAS", "an alias name (@name)")
                if at.value in self.aliases:
                    raise self.error(f"alias {at.value} is defined twice", at)
                if self.num_aps is None:
                    self.num_aps = 0
                self.aliases[at.value] = self.label()
            elif key == "Acceptance":
                count, ct = self.integer("the number of acceptance sets")
                acc_tok = ct
                acc = (count, self.acceptance(count))
            elif key == "properties":
                while self.tok.kind == "IDENT":
                    props.add(self.next().value)
            elif key == "name":
                name = _unquote(self.expect("STRING", "a quoted name").value)
            elif key == "ethiplan-norm-sets":  # our export's: the sets that track hard norms
                while self.tok.kind == "INT":
                    norm_sets.append(int(self.next().value))
            else:
                if key[:1].isupper() and key not in ("tool", "acc-name"):
                    # HOA: headers starting with an upper-case letter change the semantics.
                    raise self.error(f"unsupported header item {key}:", head,
                                     "ethiplan reads HOA:, States:, Start:, AP:, Alias:, Acceptance:, "
                                     "and ignores acc-name:, tool:, name:, properties: and lower-case items")
                while self.tok.kind in ("IDENT", "STRING", "INT", "ALIAS", "PUNCT"):
                    self.next()
        body = self.expect("BODY", "--BODY--")
        if acc is None:
            raise self.error("no Acceptance: line in the header", body)
        if not starts:
            raise self.error("no Start: line in the header", body)
        if self.num_aps is None:
            self.num_aps = 0
        states: dict[int, HoaState] = {}
        implicit = "implicit-labels" in props
        while self.tok.kind == "HEADER" and self.tok.value == "State:":
            st = self.next()
            label = None
            if self.tok.kind == "PUNCT" and self.tok.value == "[":
                self.next()
                label = self.label()
                self.expect("PUNCT", "']'", "]")
            k, kt = self.integer("a state number")
            self._check_state(k, kt, num_states)
            if k in states:
                raise self.error(f"state {k} is defined twice", kt, f"first at line {states[k].where.line}")
            sname = _unquote(self.next().value) if self.tok.kind == "STRING" else ""
            marks = self.acc_sig()
            state = HoaState(k, sname, marks, label, SourceLocation(st.line, st.column, kt.column + kt.length - st.column))
            states[k] = state
            while self.tok.kind == "INT" or (self.tok.kind == "PUNCT" and self.tok.value == "["):
                et = self.tok
                elabel = None
                if et.kind == "PUNCT":
                    self.next()
                    if label is not None:
                        raise self.error("an edge label in a state that has a state label", et)
                    elabel = self.label()
                    self.expect("PUNCT", "']'", "]")
                t, tt = self.integer("a target state")
                self._check_state(t, tt, num_states)
                if self.tok.kind == "PUNCT" and self.tok.value == "&":
                    raise self.error("alternating automata are not supported (a conjunction of targets)", self.tok)
                emarks = self.acc_sig()
                if elabel is None and label is None and not implicit and self.num_aps:
                    raise self.error("an edge without a label", et,
                                     "label it ([0&!1], [t]) or declare 'properties: implicit-labels'")
                state.edges.append(HoaEdge(elabel, t, emarks, SourceLocation(et.line, et.column, tt.column + tt.length - et.column)))
            if implicit and label is None:
                unlabelled = [e for e in state.edges if e.label is None]
                if unlabelled and len(unlabelled) != 1 << self.num_aps:
                    raise self.error(
                        f"state {k} has {len(unlabelled)} implicitly labelled edges; with {self.num_aps} APs "
                        f"it needs {1 << self.num_aps}", state.where)
        end = self.tok
        if end.kind == "ABORT":
            raise self.error("the automaton was aborted (--ABORT--)", end)
        if end.kind != "END":
            raise self.error(f"expected 'State:' or --END--, found {self.describe(end)}", end)
        self.next()
        if self.tok.kind != "EOF":
            raise self.error("a second automaton in the file; ethiplan reads one per file", self.tok)
        if num_states is None:
            num_states = max([*starts, *states, -1]) + 1
        count, cond = acc
        for s in states.values():
            for where, marks in [(s.where, s.marks), *((e.where, e.marks) for e in s.edges)]:
                bad = [m for m in marks if m >= count]
                if bad:
                    raise self.error(f"acceptance set {bad[0]} out of range", where,
                                     f"Acceptance: declares {count} sets (line {acc_tok.line})")
        inf = tuple(dict.fromkeys(cond[1])) if cond[0] == "inf" else ()
        return HoaAutomaton(self.path, self.text, num_states, starts, aps, ap_where, inf,
                            cond == ("t",), cond == ("f",), frozenset(props), name, states, implicit,
                            tuple(norm_sets))

    def _check_state(self, k: int, tok: _Tok, num_states: int | None) -> None:
        if num_states is not None and k >= num_states:
            raise self.error(f"state {k} out of range", tok, f"States: {num_states} (0..{num_states - 1})")


def parse_hoa_text(text: str, path: str = "<hoa>") -> HoaAutomaton:
    """Parse HOA v1 text (one automaton).

    Raises:
        HoaFormatError: a syntax error or an unsupported feature, located in ``text``.
    """
    return _Parser(text, path).parse()


# --- conversion -----------------------------------------------------------------------


def _letters(expr: LabelExpr, num_aps: int) -> list[bool]:
    n = 1 << num_aps
    memo: dict[int, list[bool]] = {}

    def ev(node) -> list[bool]:
        key = id(node)
        if key in memo:
            return memo[key]
        if node is True or node is False:
            out = [node] * n
        elif isinstance(node, int):
            out = [bool(l >> node & 1) for l in range(n)]
        elif node[0] == "!":
            out = [not x for x in ev(node[1])]
        elif node[0] == "&":
            out = [x and y for x, y in zip(ev(node[1]), ev(node[2]))]
        else:
            out = [x or y for x, y in zip(ev(node[1]), ev(node[2]))]
        memo[key] = out
        return out

    return ev(expr)


def _edges_per_letter(h: HoaAutomaton) -> list[list[list[tuple[int, int]]]]:
    """``out[q][letter]`` = list of (target, marks) with marks over the Inf sets (bit k = k-th Inf)."""
    k = len(h.aps)
    nl = 1 << k
    bit = {s: 1 << i for i, s in enumerate(h.inf_sets)}

    def mask(sets: Sequence[int]) -> int:
        return sum(bit.get(s, 0) for s in set(sets))

    every = 1 if h.accept_all else 0  # 't': one set on every edge, as the translator writes safety

    out = [[[] for _ in range(nl)] for _ in range(h.num_states)]
    for q, st in h.states.items():
        smarks = mask(st.marks)
        implicit_index = 0
        for e in st.edges:
            m = smarks | mask(e.marks) | every
            if st.label is not None:
                letters = _letters(st.label, k)
            elif e.label is not None:
                letters = _letters(e.label, k)
            else:
                letters = [l == implicit_index for l in range(nl)]
                implicit_index += 1
            for l in range(nl):
                if letters[l] and (e.target, m) not in out[q][l]:
                    out[q][l].append((e.target, m))
    return out


def _state_text(h: HoaAutomaton, q: int) -> str:
    st = h.states.get(q)
    return f"state {q}" + (f" ({st.name})" if st and st.name else "")


def _letter_text(h: HoaAutomaton, letter: int) -> str:
    if not h.aps:
        return "the empty letter"
    return "{" + ", ".join(a for i, a in enumerate(h.aps) if letter >> i & 1) + "}"


def _where(h: HoaAutomaton, q: int) -> SourceLocation | None:
    st = h.states.get(q)
    return st.where if st else None


def match_aps(h: HoaAutomaton, labels: Sequence[str] | None) -> None:
    """Refuse an AP that is not one of the spec's labels (located at its name)."""
    if labels is None:
        return
    import difflib

    for ap, where in zip(h.aps, h.ap_where):
        if ap not in labels:
            close = difflib.get_close_matches(ap, list(labels), n=1)
            guess = f"did you mean '{close[0]}'? " if close else ""
            declared = ", ".join(labels) if labels else "none (add a labels section)"
            raise h.error(f"unknown proposition '{ap}' in the automaton's AP: line", where,
                          guess + f"the spec's labels: {declared}")


def to_ldgba(h: HoaAutomaton, labels: Sequence[str] | None = None) -> LDGBA:
    """The LDGBA of a parsed HOA automaton (see the module docstring).

    Args:
        h: the automaton.
        labels: the spec's label names; an AP outside them is an error.

    Raises:
        HoaFormatError: an unknown AP, or the automaton is not limit-deterministic.
    """
    from ethiplan.automata.translate import _finish, _merge_empty, _minimise  # noqa: PLC0415

    match_aps(h, labels)
    nl = 1 << len(h.aps)
    f = 1 if h.accept_all else len(h.inf_sets)
    full = (1 << f) - 1
    per = _edges_per_letter(h)
    n = h.num_states
    # A virtual start state for several Start: lines; its edges are the union
    # of theirs with the marks dropped (each is taken at most once).
    if len(set(h.starts)) > 1:
        per.append([sorted({(t, 0) for s in set(h.starts) for t, _ in per[s][l]}) for l in range(nl)])
        start = n
        n += 1
    else:
        start = h.starts[0]
    labelled = [[(t, m) for l in range(nl) for t, m in per[q][l]] for q in range(n)]

    # Live states: those that reach an accepting SCC (none for 'f').
    if h.accept_none:
        live = [False] * n
    else:
        good = [False] * n
        for comp in accepting_sccs(n, labelled, full):
            for v in comp:
                good[v] = True
        preds: list[set[int]] = [set() for _ in range(n)]
        for q in range(n):
            for t, _ in labelled[q]:
                preds[t].add(q)
        stack = [q for q in range(n) if good[q]]
        while stack:
            v = stack.pop()
            for u in preds[v]:
                if not good[u]:
                    good[u] = True
                    stack.append(u)
        live = good
    per = [[[(t, m) for t, m in per[q][l] if live[t]] for l in range(nl)] for q in range(n)]
    reach = {start}
    stack = [start]
    while stack:
        q = stack.pop()
        for l in range(nl):
            for t, _ in per[q][l]:
                if t not in reach:
                    reach.add(t)
                    stack.append(t)
    states = sorted(q for q in reach if live[q])

    # Q_D: the largest set of deterministic states closed under (live) successors.
    det = {q for q in states if all(len({t for t, _ in per[q][l]}) <= 1 for l in range(nl))}
    while True:
        bad = {q for q in det if any(t not in det for l in range(nl) for t, _ in per[q][l])}
        if not bad:
            break
        det -= bad
    # Every accepting cycle must lie in Q_D.
    sub = [[(t, m) for l in range(nl) for t, m in per[q][l]] if q in reach and live[q] else [] for q in range(n)]
    cyc = accepting_sccs(n, sub, full)
    for comp in cyc:
        outside = sorted(q for q in comp if q not in det)
        if outside:
            raise _not_limit_deterministic(h, per, det, outside[0], comp, nl, start)

    # Recognised jumps: t in Q_D whose every live edge is an edge of s on the same letter.
    qn = [q for q in states if q not in det]
    jumps: dict[int, list[int]] = {}
    covered: dict[int, set[tuple[int, int]]] = {}
    for s in qn:
        cands = []
        targets_s = [{t for t, _ in per[s][l]} for l in range(nl)]
        for t in sorted(det):
            edges_t = [(l, per[t][l][0][0]) for l in range(nl) if per[t][l]]
            if edges_t and all(d in targets_s[l] for l, d in edges_t):
                cands.append((t, frozenset(edges_t)))
        # Keep a jump only if no other one explains a superset of its edges.
        kept = [(t, e) for t, e in cands
                if not any(e < e2 or (e == e2 and t2 < t) for t2, e2 in cands)]
        jumps[s] = [t for t, _ in kept]
        covered[s] = set().union(*(e for _, e in kept)) if kept else set()

    raw = Raw(nl, f)
    ids: dict[object, int] = {}
    todo: list[object] = []

    def state_id(key) -> int:
        if key not in ids:
            ids[key] = len(raw.succ)
            raw.succ.append([])
            raw.marks.append([])
            raw.epsilon.append([])
            raw.is_det.append(key == "trap" or isinstance(key, int))
            raw.names.append(_name(h, key))
            todo.append(key)
        return ids[key]

    trap = state_id("trap")
    raw.trap = trap

    def macro_or_state(N: frozenset, D: frozenset):
        if not N:
            if not D:
                return "trap"
            if len(D) == 1:
                return next(iter(D))
        return (N, D)

    if not live[start]:
        init_key = "trap"
    elif start in det:
        init_key = start
    else:
        init_key = (frozenset({start}), frozenset())
    raw.initial = state_id(init_key)
    while todo:
        key = todo.pop()
        q = ids[key]
        if key == "trap":
            raw.succ[q] = [q] * nl
            raw.marks[q] = [0] * nl
            continue
        if isinstance(key, int):
            succ, marks = [], []
            for l in range(nl):
                if per[key][l]:
                    # one target; several edges to it with different marks take their
                    # union: a run taking that edge forever can alternate between them
                    t = per[key][l][0][0]
                    succ.append(state_id(t))
                    m = 0
                    for _, m2 in per[key][l]:
                        m |= m2
                    marks.append(m)
                else:
                    succ.append(trap)
                    marks.append(0)
            raw.succ[q], raw.marks[q] = succ, marks
            continue
        N, D = key
        eps = sorted({t for s in N for t in jumps[s]} | set(D))
        raw.epsilon[q] = [state_id(t) for t in eps]
        succ = []
        for l in range(nl):
            N2 = frozenset(t for s in N for t, _ in per[s][l] if t not in det)
            D2 = frozenset(t for s in N for t, _ in per[s][l] if t in det and (l, t) not in covered[s])
            succ.append(state_id(macro_or_state(N2, D2)))
        raw.succ[q], raw.marks[q] = succ, [0] * nl
        if len(ids) > MAX_MACRO_STATES:
            raise h.error(f"the initial part of the automaton grows past {MAX_MACRO_STATES} states "
                          "when made deterministic", _where(h, start),
                          "reduce the automaton (e.g. with Spot's autfilt --small) or write its initial part deterministically")
    raw = _merge_empty(raw)
    raw = _minimise(raw)
    formula = h.name or Path(h.path).name
    out = _finish(raw, h.aps, formula, lambda s: s)
    norms = sum(1 << h.inf_sets.index(k) for k in set(h.norm_sets) if k in h.inf_sets) if not h.accept_all else 0
    if norms and norms != (1 << out.num_sets) - 1:  # a task needs a set of its own (LDGBA.norm_sets)
        out = replace(out, norm_sets=norms)
    out.check()
    return out


def _name(h: HoaAutomaton, key) -> str:
    if key == "trap":
        return "trap"
    if isinstance(key, int):
        st = h.states.get(key)
        return st.name if st and st.name else str(key)
    N, D = key
    text = "{" + ",".join(str(s) for s in sorted(N)) + "}"
    if D:
        text += " jump to {" + ",".join(str(d) for d in sorted(D)) + "}"
    return text


def _not_limit_deterministic(h, per, det, q, comp, nl, start) -> HoaFormatError:
    """Why state q (on an accepting cycle, outside Q_D) breaks limit-determinism."""
    # Find a nondeterministic state reachable from q (q itself first).
    parent = {q: None}
    order = [q]
    for v in order:
        for l in range(nl):
            ts = sorted({t for t, _ in per[v][l]})
            if len(ts) > 1:
                path = []
                x = v
                while x is not None:
                    path.append(x)
                    x = parent[x]
                path.reverse()
                if v == q:
                    detail = (f"{_state_text(h, q)} lies on an accepting cycle but is nondeterministic: "
                              f"on {_letter_text(h, l)} it moves to {', '.join(map(str, ts))}")
                else:
                    detail = (f"{_state_text(h, q)} lies on an accepting cycle but reaches the "
                              f"nondeterministic {_state_text(h, v)} (path {' -> '.join(map(str, path))}; on "
                              f"{_letter_text(h, l)} it moves to {', '.join(map(str, ts))})")
                return h.error(
                    "the automaton is not limit-deterministic: " + detail, _where(h, q),
                    "every state reachable from an accepting cycle must be deterministic; make it "
                    "semi-deterministic (Owl: ltl2ldgba; Spot: ltl2tgba or autfilt with -x sd)")
            for t, _ in per[v][l]:
                if t not in parent:
                    parent[t] = v
                    order.append(t)
    raise AssertionError("a state outside Q_D reaches no nondeterministic state")


def load_hoa(path: str | Path, labels: Sequence[str] | None = None, *, shown: str | None = None) -> LDGBA:
    """Read a HOA file and convert it (:func:`parse_hoa_text`, :func:`to_ldgba`).

    ``shown`` is the name errors use for the file (default ``str(path)``).

    Raises:
        HoaFormatError: the file cannot be read, or see :func:`to_ldgba`.
    """
    name = shown or str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise HoaFormatError(f"cannot read the automaton: not UTF-8 text ({exc.reason})", path=name) from None
    except OSError as exc:
        raise HoaFormatError(f"cannot read the automaton: {exc.strerror or exc}", path=name) from None
    return to_ldgba(parse_hoa_text(text, name), labels)


# --- conjunction with hard norms ---------------------------------------------------------


def _lift(aut: LDGBA, aps: tuple[str, ...]) -> list[list[int]]:
    """``letter_map[l]`` = aut's letter for letter l over ``aps`` (a superset of aut.aps)."""
    pos = [aps.index(a) for a in aut.aps]
    return [sum(1 << i for i, p in enumerate(pos) if l >> p & 1) for l in range(1 << len(aps))]


def _nontrivial_sets(norm: LDGBA) -> list[int]:
    """The norm's acceptance sets that say more than "stay out of the trap"."""
    qn = [q for q in range(norm.num_states) if q not in norm.deterministic]
    succs = [[t for t in set(norm.succ[q]) if t not in norm.deterministic] for q in range(norm.num_states)]
    cyclic = any(len(c) > 1 or c[0] in succs[c[0]] for c in strongly_connected_components(qn, succs.__getitem__))
    out = []
    for k in range(norm.num_sets):
        trivial = not cyclic and all(
            norm.marks[q][l] >> k & 1
            for q in norm.deterministic if q not in norm.trap
            for l in range(norm.num_letters) if norm.succ[q][l] not in norm.trap)
        if not trivial:
            out.append(k)
    return out


def conjoin(task: LDGBA, norm: LDGBA, formula: str = "") -> LDGBA:
    """The product automaton of ``task`` and a deterministic ``norm`` (no epsilon-jumps).

    States are pairs; Q_D is the pairs whose task state is in Q_D (the norm is
    deterministic everywhere), the task's jumps move the task component, and
    the acceptance sets are the task's followed by the norm's. The norm's
    marks are dropped on pairs outside Q_D: an accepting run stays in Q_D
    from some point on, so they do not change the language (the same argument
    as for the task's own marks, which never lie outside Q_D).

    Raises:
        ValueError: ``norm`` has epsilon-jumps (callers check and explain).
    """
    from ethiplan.automata.translate import _finish, _merge_empty, _minimise  # noqa: PLC0415

    if norm.num_epsilon:
        raise ValueError("conjoin: the norm automaton has epsilon-jumps")
    aps = tuple(sorted(set(task.aps) | set(norm.aps)))
    nl = 1 << len(aps)
    lt, ln = _lift(task, aps), _lift(norm, aps)
    keep = _nontrivial_sets(norm)
    f = task.num_sets + len(keep)

    def norm_marks(m: int) -> int:
        return sum(1 << i for i, k in enumerate(keep) if m >> k & 1)

    raw = Raw(nl, f)
    ids: dict[tuple[int, int], int] = {}
    todo: list[tuple[int, int]] = []

    def sid(p: tuple[int, int]) -> int:
        if p not in ids:
            ids[p] = len(raw.succ)
            raw.succ.append([])
            raw.marks.append([])
            raw.epsilon.append([])
            raw.is_det.append(p[0] in task.deterministic)
            names = (task.names[p[0]] if task.names else str(p[0]), norm.names[p[1]] if norm.names else str(p[1]))
            raw.names.append(f"{names[0]} x {names[1]}")
            todo.append(p)
        return ids[p]

    # one trap for the pairs with an empty language, found below by _merge_empty
    raw.trap = sid((-1, -1))
    raw.is_det[raw.trap] = True
    raw.initial = sid((task.initial, norm.initial))
    while todo:
        p = todo.pop()
        q = ids[p]
        if p == (-1, -1):
            raw.succ[q], raw.marks[q] = [q] * nl, [0] * nl
            continue
        a, b = p
        in_d = a in task.deterministic
        succ, marks = [], []
        for l in range(nl):
            x, y = lt[l], ln[l]
            a2, b2 = task.succ[a][x], norm.succ[b][y]
            if a2 in task.trap or b2 in norm.trap:
                succ.append(raw.trap)
                marks.append(0)
                continue
            succ.append(sid((a2, b2)))
            marks.append(task.marks[a][x] | (norm_marks(norm.marks[b][y]) << task.num_sets) if in_d else 0)
        raw.succ[q], raw.marks[q] = succ, marks
        raw.epsilon[q] = [sid((t, b)) for t in task.epsilon[a]]
    raw = _merge_empty(raw)
    raw = _minimise(raw)
    out = _finish(raw, aps, formula or f"({task.formula}) & ({norm.formula})", lambda s: s)
    # The norm's sets come after the task's; the task's own norm sets stay what they were. A task
    # with no set of its own leaves them unmarked (LDGBA.norm_sets).
    if task.num_sets:
        out = replace(out, norm_sets=task.norm_sets | (((1 << f) - 1) & ~((1 << task.num_sets) - 1)))
    out.check()
    return out
