"""LTL: the formula type and printers, the parser, simplification and a lasso evaluator."""

from ethiplan.ltl.formula import Formula, atomic_propositions
from ethiplan.ltl.parse import ap_occurrences, parse_ltl

__all__ = ["Formula", "ap_occurrences", "atomic_propositions", "parse_ltl"]
