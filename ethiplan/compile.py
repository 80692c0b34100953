"""A spec compiled once: spec -> LDGBA -> product -> analysis (:func:`compile_spec`).

Every command, benchmark and the learner start from the same chain: translate
``task & hard`` into an LDGBA (:func:`ethiplan.automata.translate`), build the
product with the grid POMDP (Definition 3, :func:`ethiplan.product.build_product`),
and, when an optimum is needed, model-check the fully observable product
(:func:`ethiplan.verify.analyse`). :func:`compile_spec` runs the chain once
per spec object and keeps the result; the analysis is computed on first use
(per discount), so a command that never needs the optimum never pays for it.

The module sits beside the packages it ties together (product, verify) rather
than inside one of them, so neither package imports the other back.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field

from ethiplan.automata.ldgba import LDGBA
from ethiplan.product.product import Product, build_product, translate_spec
from ethiplan.spec.model import Spec

_CACHE_SIZE = 16
"""Compiled specs kept (a command holds one or two; the benchmarks a handful)."""

_cache: OrderedDict[int, Compiled] = OrderedDict()
_lock = threading.Lock()


@dataclass(frozen=True, eq=False)
class Compiled:
    """A spec with its automaton and product, and its analyses computed on demand.

    Attributes:
        spec: the spec.
        ldgba: the LDGBA of ``spec.formula_text()`` (``task & hard``).
        product: the product POMDP of the spec's grid and ``ldgba``.
    """

    spec: Spec
    ldgba: LDGBA
    product: Product
    _analyses: dict = field(default_factory=dict, init=False, repr=False)

    @property
    def analysis(self):
        """:func:`ethiplan.verify.analyse` of the spec at its own discount (computed once)."""
        return self.analysis_at(None)

    def analysis_at(self, gamma: float | None = None):
        """:func:`ethiplan.verify.analyse` at discount ``gamma`` (None: the spec's), computed once per discount."""
        from ethiplan.verify import analyse

        g = float(self.spec.training.get("gamma", 0.95) if gamma is None else gamma)
        if g not in self._analyses:
            self._analyses[g] = analyse(self.spec, self.ldgba, gamma=g, product=self.product)
        return self._analyses[g]


def _translate_located(spec: Spec) -> LDGBA:
    """:func:`translate_spec`, its refusal (too many propositions or guesses) located at the task.

    The translator sees one formula, ``task & hard``; its limits are about
    that formula, so the error points at the task (the hint names the norms
    when there are any).
    """
    from ethiplan.automata.translate import TranslationError

    try:
        return translate_spec(spec)
    except TranslationError as exc:
        message = str(exc).removeprefix("translate: ")
        norms = f" and the {len(spec.hard)} hard norm{'s' if len(spec.hard) != 1 else ''}" if spec.hard else ""
        raise spec.error(f"the task{norms} cannot be translated to an automaton: {message}",
                         getattr(spec.task, "span", None),
                         hint="split the task into fewer propositions (merge labels that play the same role)"
                         ) from None


def compile_spec(spec: Spec) -> Compiled:
    """The :class:`Compiled` form of ``spec``: built on the first call for this spec object, then reused.

    Specs are kept by identity (a ``Spec`` holds dicts and is compared without
    its training section, so equality is no cache key); the
    :data:`_CACHE_SIZE` most recent ones stay.

    Raises:
        SpecError: the formula is beyond the translator (too many propositions or guesses),
            located at the spec's task.
    """
    key = id(spec)
    with _lock:
        hit = _cache.get(key)
        if hit is not None and hit.spec is spec:
            _cache.move_to_end(key)
            return hit
    ldgba = _translate_located(spec)
    compiled = Compiled(spec, ldgba, build_product(spec, ldgba))
    with _lock:
        _cache[key] = compiled
        _cache.move_to_end(key)
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return compiled


def compiled_with(spec: Spec, product: Product) -> Compiled:
    """The :class:`Compiled` form of ``spec`` around ``product``: :func:`compile_spec`'s, whose analyses are
    shared, when ``product`` is its product; else one for that product (a product built by hand)."""
    compiled = compile_spec(spec)
    return compiled if compiled.product is product else Compiled(spec, product.ldgba, product)
