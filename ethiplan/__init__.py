"""ethiplan: motion planning under ethical constraints.

The data flows one way: spec text -> ``Spec`` -> LTL formula -> LDGBA ->
product POMDP -> environment -> learner -> run folder -> eval / render.
Heavy dependencies (torch, gymnasium) are imported only where they are used,
so ``ethiplan --help`` and ``ethiplan check`` start quickly.
"""

__version__ = "0.1.0"
