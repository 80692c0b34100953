"""The models a spec compiles to: the grid POMDP and its product with the LDGBA.

* :mod:`ethiplan.product.grid`: the grid POMDP (Definition 1) as numpy tables;
* :mod:`ethiplan.product.product`: the product with the LDGBA (Definition 3, eqs. (4)-(8)).

Plain numpy: environments (:mod:`ethiplan.envs`) and the model checker
(:mod:`ethiplan.verify`) are both built on these tables.
"""

from ethiplan.product.product import InvalidActionError, Product, build_product, translate_spec

__all__ = ["InvalidActionError", "Product", "build_product", "translate_spec"]
