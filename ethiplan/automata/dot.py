"""Graphviz (dot) drawing of an LDGBA: Q_N and Q_D in separate clusters,
epsilon-jumps dashed, acceptance marks in braces, the trap greyed."""

from __future__ import annotations

from ethiplan.automata.hoa import guard
from ethiplan.automata.ldgba import LDGBA


def _label(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _guard_text(aut: LDGBA, letters: list[int]) -> str:
    return guard(letters, len(aut.aps), names=aut.aps, sep=" & ")


def to_dot(aut: LDGBA) -> str:
    """A ``digraph`` for Graphviz."""
    lines = ["digraph ldgba {", "  rankdir=LR;", '  node [shape=circle, fontname="Helvetica"];',
             '  edge [fontname="Helvetica", fontsize=10];',
             f"  label={_label(aut.formula)}; labelloc=t;" if aut.formula else "",
             '  init [shape=point, label=""];']
    qn = [q for q in range(aut.num_states) if q not in aut.deterministic]
    qd = [q for q in range(aut.num_states) if q in aut.deterministic]

    def node(q: int) -> str:
        name = aut.names[q] if aut.names else ""
        text = f"{q}\\n{name}" if name else str(q)
        style = ', style=filled, fillcolor="#dddddd"' if q in aut.trap else ""
        return f"    {q} [label={_label(text).replace(chr(92) * 2 + 'n', chr(92) + 'n')}{style}];"

    for cluster, title, states in (("cluster_qn", "Q_N (initial part)", qn),
                                   ("cluster_qd", "Q_D (deterministic part)", qd)):
        if not states:
            continue
        lines.append(f"  subgraph {cluster} {{")
        lines.append(f"    label={_label(title)}; style=rounded; color=gray;")
        lines.extend(node(q) for q in states)
        lines.append("  }")
    lines.append(f"  init -> {aut.initial};")
    for q in range(aut.num_states):
        groups: dict[tuple[int, int], list[int]] = {}
        for l in range(aut.num_letters):
            groups.setdefault((aut.succ[q][l], aut.marks[q][l]), []).append(l)
        for (t, m), letters in sorted(groups.items()):
            text = _guard_text(aut, letters)
            if m:
                text += " {" + ",".join(str(i) for i in range(aut.num_sets) if m >> i & 1) + "}"
            lines.append(f"  {q} -> {t} [label={_label(text)}];")
        for t in aut.epsilon[q]:
            lines.append(f'  {q} -> {t} [label="ε", style=dashed];')
    lines.append("}")
    return "\n".join(x for x in lines if x) + "\n"
