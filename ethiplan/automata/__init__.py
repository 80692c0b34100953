"""Automata: the LDGBA type, the LTL translation, HOA and Graphviz output, summaries."""

from __future__ import annotations

from ethiplan.automata.ldgba import LDGBA


# Imported eagerly: a lazy wrapper named like the submodule would be replaced by
# the submodule object as soon as ``ethiplan.automata.translate`` is imported.
from ethiplan.automata.translate import TranslationError, translate  # noqa: E402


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


__all__ = ["LDGBA", "TranslationError", "automaton_summary", "translate"]
