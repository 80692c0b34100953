"""Automata: the LDGBA type, the LTL translation, HOA and Graphviz output, summaries."""

from __future__ import annotations

from ethiplan.automata.ldgba import LDGBA


def translate(formula):  # noqa: D103 - re-exported lazily to keep imports light
    from ethiplan.automata.translate import translate as _translate

    return _translate(formula)


translate.__doc__ = "Translate an LTL formula (or its text) into an LDGBA; see ethiplan.automata.translate."


def automaton_summary(aut: LDGBA) -> dict:
    """Sizes of an LDGBA, for ``ethiplan check`` and ``ethiplan ltl --stats``.

    Keys: states, initial_part (|Q_N|), deterministic_part (|Q_D|), acceptance_sets,
    epsilon_jumps, trap_states, edges (letter transitions grouped by source and
    target, as the HOA export labels them), aps.
    """
    edges = sum(len(set(row)) for row in aut.succ)
    return {
        "states": aut.num_states,
        "initial_part": aut.num_states - len(aut.deterministic),
        "deterministic_part": len(aut.deterministic),
        "acceptance_sets": aut.num_sets,
        "epsilon_jumps": aut.num_epsilon,
        "trap_states": len(aut.trap),
        "edges": edges,
        "aps": list(aut.aps),
    }


__all__ = ["LDGBA", "automaton_summary", "translate"]
