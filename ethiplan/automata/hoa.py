"""HOA v1 (Hanoi Omega-Automata format) export of an LDGBA, and a small reader.

HOA has no epsilon-transitions, so :func:`to_hoa` exports the language-
equivalent automaton in which each jump q -> t is folded into q: q gets, on
every letter, t's outgoing edge with t's marks (as Owl does). Q_D is
deterministic and marks lie only on edges into Q_D, so the result is
semi-deterministic; the properties line claims only what :func:`to_hoa`
checked on the exported edges.

:func:`parse_hoa` reads the subset that ethiplan writes (explicit labels,
transition-based ``Inf`` conjunctions), enough for the tests to check that an
export accepts the same lasso words as its LDGBA. Other tools' automata (Owl,
Spot) are read into an LDGBA by :mod:`ethiplan.automata.hoa_read`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable, Sequence

from ethiplan.automata.algorithms import lasso_product_accepts
from ethiplan.automata.bdd import BDD, FALSE_NODE, TRUE_NODE
from ethiplan.automata.ldgba import LDGBA
from ethiplan.errors import EthiplanError
from ethiplan.graphs import reachable

Edge = tuple[int, int, int]  # (target, marks, letter)


def folded_edges(aut: LDGBA) -> list[list[Edge]]:
    """Each state's edges once epsilon-jumps are folded into their sources."""
    out: list[list[Edge]] = []
    for q in range(aut.num_states):
        edges = {(aut.succ[q][l], aut.marks[q][l], l) for l in range(aut.num_letters)}
        for t in aut.epsilon[q]:
            # edges into the trap (empty language) add nothing to a jump
            edges.update((aut.succ[t][l], aut.marks[t][l], l) for l in range(aut.num_letters)
                         if aut.succ[t][l] not in aut.trap)
        out.append(sorted(edges, key=lambda e: (e[2], e[0], e[1])))
    return out


def _cube_text(cube: tuple[int, int], names: Sequence[str] | None = None, sep: str = "&") -> str:
    care, value = cube
    nm = (lambda i: names[i]) if names else str
    lits = [nm(i) if value >> i & 1 else f"!{nm(i)}" for i in range(care.bit_length()) if care >> i & 1]
    return sep.join(lits) if lits else "t"


def guard(letters: Iterable[int], num_aps: int, names: Sequence[str] | None = None,
          sep: str = "&") -> str:
    """A compact HOA label for a set of letters: a greedy cover by prime
    implicants for up to 6 propositions, disjoint BDD cubes beyond. With
    ``names``, propositions are written by name (for dot) instead of index."""
    letters = set(letters)
    if len(letters) == 1 << num_aps:
        return "t"
    if not letters:
        return "f"
    if num_aps <= 6:
        full = (1 << num_aps) - 1
        # implicants: cubes (care mask, value) whose letters all lie in the set
        implicants = []
        for care in range(full + 1):
            free = full & ~care
            for value in range(full + 1):
                if value & ~care:
                    continue
                covered, ok = set(), True
                sub = free
                while True:
                    letter = value | sub
                    if letter not in letters:
                        ok = False
                        break
                    covered.add(letter)
                    if sub == 0:
                        break
                    sub = (sub - 1) & free
                if ok:
                    implicants.append(((care, value), covered))
        primes = [(c, cov) for c, cov in implicants
                  if not any(cov < cov2 for _, cov2 in implicants)]
        todo, chosen = set(letters), []
        while todo:
            best = max(primes, key=lambda p: (len(p[1] & todo), -bin(p[0][0]).count("1")))
            chosen.append(best[0])
            todo -= best[1]
        return " | ".join(_cube_text(c, names, sep) for c in sorted(chosen, key=lambda c: (-c[1], c[0])))
    b = BDD()
    node = FALSE_NODE
    for letter in sorted(letters):
        cube = TRUE_NODE
        for i in range(num_aps):
            v = b.variable(i)
            cube = b.and_(cube, v if letter >> i & 1 else b.not_(v))
        node = b.or_(node, cube)
    cubes = []
    for path in b.cubes(node):
        care = sum(1 << v for v, _ in path)
        value = sum(1 << v for v, val in path if val)
        cubes.append(_cube_text((care, value), names, sep))
    return " | ".join(cubes)


def _quote(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _acceptance(f: int) -> tuple[str, str]:
    if f == 0:
        return "all", "0 t"
    name = "Buchi" if f == 1 else f"generalized-Buchi {f}"
    return name, f"{f} " + "&".join(f"Inf({i})" for i in range(f))


def to_hoa(aut: LDGBA) -> str:
    """The LDGBA in HOA v1, epsilon-jumps folded (see the module docstring)."""
    f = aut.num_sets
    edges = folded_edges(aut)
    if f == 0:
        # 'eventually in Q_D forever' becomes one Büchi set on the edges leaving Q_D
        f = 1
        edges = [[(t, 1 if q in aut.deterministic else 0, l) for t, _, l in es]
                 for q, es in enumerate(edges)]
    # Keep the states reachable by the folded edges, breadth-first from q0.
    order = reachable([aut.initial], lambda q: [t for t, _, _ in edges[q]])
    new = {q: i for i, q in enumerate(order)}
    n_aps = len(aut.aps)
    # Check the properties we claim on the exported edges.
    deterministic = complete = True
    for q in order:
        per_letter: dict[int, int] = {}
        for _, _, l in edges[q]:
            per_letter[l] = per_letter.get(l, 0) + 1
        if any(c > 1 for c in per_letter.values()):
            deterministic = False
        if len(per_letter) < aut.num_letters:
            complete = False
    semi = _semi_deterministic(order, edges)
    props = ["trans-labels", "explicit-labels", "trans-acc"]
    if complete:
        props.append("complete")
    if deterministic:
        props.append("deterministic")
    elif semi:
        props.append("semi-deterministic")
    acc_name, acceptance = _acceptance(f)
    lines = [
        "HOA: v1",
        f"name: {_quote(aut.formula)}" if aut.formula else None,
        f"States: {len(order)}",
        f"Start: {new[aut.initial]}",
        f"AP: {n_aps}" + "".join(" " + _quote(a) for a in aut.aps),
        f"acc-name: {acc_name}",
        f"Acceptance: {acceptance}",
        "properties: " + " ".join(props),
        # lower case: other tools ignore it; ethiplan reads the norms' sets back (LDGBA.norm_sets)
        ("ethiplan-norm-sets: " + " ".join(str(j) for j in range(f) if aut.norm_sets >> j & 1)
         if aut.norm_sets else None),
        "--BODY--",
    ]
    lines = [x for x in lines if x is not None]
    for q in order:
        name = aut.names[q] if aut.names else ""
        lines.append(f"State: {new[q]}" + (f" {_quote(name)}" if name else ""))
        groups: dict[tuple[int, int], list[int]] = {}
        for t, m, l in edges[q]:
            groups.setdefault((new[t], m), []).append(l)
        for (t, m), letters in sorted(groups.items()):
            acc = " {" + " ".join(str(i) for i in range(f) if m >> i & 1) + "}" if m else ""
            lines.append(f"[{guard(letters, n_aps)}] {t}{acc}")
    lines.append("--END--")
    return "\n".join(lines) + "\n"


def _semi_deterministic(order: Sequence[int], edges: Sequence[Sequence[Edge]]) -> bool:
    """Every state reachable from the target of a marked edge has one edge per letter."""
    start = {t for q in order for t, m, _ in edges[q] if m}
    for q in reachable(sorted(start), lambda v: [t for t, _, _ in edges[v]]):
        letters = [l for _, _, l in edges[q]]
        if len(letters) != len(set(letters)):
            return False
    return True


# --- reading -------------------------------------------------------------------


class HoaError(EthiplanError):
    """A HOA text is malformed or uses features the reader does not support."""


@dataclass(frozen=True)
class Hoa:
    """A transition-based generalized Büchi automaton read from HOA.

    ``edges[q]`` lists (guard, target, marks); guards are evaluated on letters
    over ``aps`` (bit i = aps[i]).
    """

    aps: tuple[str, ...]
    start: int
    num_sets: int
    edges: tuple[tuple[tuple["Guard", int, int], ...], ...]
    properties: frozenset[str]

    def accepts_lasso(self, prefix: Sequence[Iterable[str]], loop: Sequence[Iterable[str]]) -> bool:
        """Whether the automaton accepts ``prefix . loop^omega``."""
        idx = {a: i for i, a in enumerate(self.aps)}
        letters = [sum(1 << idx[a] for a in set(x) if a in idx) for x in list(prefix) + list(loop)]

        def moves(q: int, letter: int):
            for g, t, m in self.edges[q]:
                if g.holds(letter):
                    yield t, m, True

        return lasso_product_accepts(len(self.edges), self.num_sets, self.start, len(prefix),
                                     letters, moves)


class Guard:
    """A parsed HOA label: a Boolean expression over AP indices."""

    _TOKEN = re.compile(r"\s*(?:(\d+)|(t)|(f)|(!)|(&)|(\|)|(\()|(\)))")

    def __init__(self, text: str) -> None:
        self.text = text
        self._tokens = self._lex(text)
        self._pos = 0
        self._tree = self._or()
        if self._pos != len(self._tokens):
            raise HoaError(f"parse_hoa: bad label [{text}]")

    def _lex(self, text: str) -> list[str]:
        out, pos = [], 0
        text = text.strip()
        while pos < len(text):
            m = self._TOKEN.match(text, pos)
            if not m or m.end() == pos:
                raise HoaError(f"parse_hoa: bad label [{text}]")
            out.append(m.group(0).strip())
            pos = m.end()
        return out

    def _peek(self) -> str | None:
        return self._tokens[self._pos] if self._pos < len(self._tokens) else None

    def _or(self):
        node = self._and()
        while self._peek() == "|":
            self._pos += 1
            node = ("|", node, self._and())
        return node

    def _and(self):
        node = self._not()
        while self._peek() == "&":
            self._pos += 1
            node = ("&", node, self._not())
        return node

    def _not(self):
        tok = self._peek()
        if tok is None:
            raise HoaError(f"parse_hoa: bad label [{self.text}]")
        self._pos += 1
        if tok == "!":
            return ("!", self._not())
        if tok == "(":
            node = self._or()
            if self._peek() != ")":
                raise HoaError(f"parse_hoa: bad label [{self.text}]")
            self._pos += 1
            return node
        if tok in ("t", "f"):
            return tok == "t"
        if tok.isdigit():
            return int(tok)
        raise HoaError(f"parse_hoa: bad label [{self.text}]")

    def holds(self, letter: int) -> bool:
        def ev(node) -> bool:
            if isinstance(node, bool):
                return node
            if isinstance(node, int):
                return bool(letter >> node & 1)
            if node[0] == "!":
                return not ev(node[1])
            if node[0] == "&":
                return ev(node[1]) and ev(node[2])
            return ev(node[1]) or ev(node[2])

        return ev(self._tree)


def _split_quoted(s: str) -> list[str]:
    return [m.replace('\\"', '"').replace("\\\\", "\\") for m in re.findall(r'"((?:[^"\\]|\\.)*)"', s)]


def parse_hoa(text: str) -> Hoa:
    """Read one automaton (the first) written by :func:`to_hoa`."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines or lines[0] != "HOA: v1":
        raise HoaError("parse_hoa: the text does not start with 'HOA: v1'")
    header: dict[str, str] = {}
    i = 1
    while i < len(lines) and lines[i] != "--BODY--":
        key, _, value = lines[i].partition(":")
        header[key.strip()] = value.strip()
        i += 1
    if i == len(lines):
        raise HoaError("parse_hoa: no --BODY--")
    n = int(header["States"])
    start = int(header["Start"])
    ap_field = header.get("AP", "0")
    aps = tuple(_split_quoted(ap_field))
    if int(ap_field.split()[0]) != len(aps):
        raise HoaError("parse_hoa: the AP count does not match the names")
    acc = header.get("Acceptance", "0 t").split(None, 1)
    num_sets = int(acc[0])
    cond = acc[1].replace(" ", "") if len(acc) > 1 else "t"
    if num_sets == 0:
        if cond != "t":
            raise HoaError(f"parse_hoa: unsupported acceptance {cond}")
    elif cond != "&".join(f"Inf({k})" for k in range(num_sets)):
        raise HoaError(f"parse_hoa: unsupported acceptance {cond} (only Inf conjunctions)")
    edges: list[list[tuple[Guard, int, int]]] = [[] for _ in range(n)]
    q = -1
    for ln in lines[i + 1:]:
        if ln == "--END--":
            break
        if ln.startswith("State:"):
            q = int(ln.split()[1])
            continue
        m = re.match(r"\[(.*)\]\s*(\d+)\s*(?:\{([\d\s]*)\})?\s*$", ln)
        if not m or q < 0:
            raise HoaError(f"parse_hoa: cannot read the edge line {ln!r}")
        marks = sum(1 << int(k) for k in (m.group(3) or "").split())
        edges[q].append((Guard(m.group(1)), int(m.group(2)), marks))
    props = frozenset(header.get("properties", "").split())
    return Hoa(aps, start, num_sets, tuple(tuple(e) for e in edges), props)
