"""The update's hot calls through ``torch.compile`` (``torch_compile``), with a way back to eager.

An update of these small networks costs per operator call, not per row: a
few hundred ATen calls forward and backward, a Python loop over the LSTM's
steps, the clip and the optimiser. ``torch.compile`` (TorchInductor, which
on a CPU writes and builds C++ with the system's compiler) fuses the loss's
forward, its targets and, through AOTAutograd, its backward into a few
kernels, and the gradient clip into another (Adam's step is one fused kernel
already, which Dynamo calls as it is).

What it costs: each new network shape compiles its graphs (the loss, its
self-imitation variant once that term starts, and the step) in seconds, the
very first on a machine in about half a minute; TorchInductor's cache keeps
them for later runs.
What changes: the floating-point order of the fused kernels, so a compiled run
is reproducible on its own (same machine, same seed, same result), not step
for step equal to an eager one.

If compiling fails (no C++ compiler, an unsupported platform), the first
update says why in a :class:`RuntimeWarning` and the run goes on eagerly, from
the same batch: it is then the eager run step for step.
"""

from __future__ import annotations

import logging
import warnings
from typing import Callable

# torch.optim's step opens a profiler range, which Dynamo leaves out of the graph with a warning on
# every run's first compile: nothing a user can act on.
_QUIET = ("torch._dynamo.variables.ctx_manager",)


class UpdateCompiler:
    """The loss and the gradient step of an update, compiled or eager.

    ``untried`` is true until the first compiled update has run: a failure
    then goes back to eager (:meth:`give_up`); later failures are errors.
    """

    def __init__(self, loss: Callable, apply_gradients: Callable, enabled: bool) -> None:
        self._eager = (loss, apply_gradients)
        self.untried = enabled
        self.error: str | None = None
        if enabled:
            import torch

            for name in _QUIET:
                logging.getLogger(name).setLevel(logging.ERROR)
            # Dynamo's guards hold each trainer's own objects (its optimiser's identity among them), so
            # every run in a process adds a compiled entry; past its recompile limit (8) Dynamo would
            # quietly run the update eagerly, as it did on the ninth run of a sequential sweep. Each run
            # starts from an empty in-memory cache instead (the disk cache still spares the C++ builds).
            torch.compiler.reset()
            self.loss, self.apply_gradients = torch.compile(loss), torch.compile(apply_gradients)
        else:
            self.loss, self.apply_gradients = loss, apply_gradients

    @property
    def compiled(self) -> bool:
        return self.loss is not self._eager[0]

    def give_up(self, error: BaseException) -> None:
        """Back to eager for the rest of the run, after ``error`` in the first compiled update."""
        first = str(error).strip().splitlines()
        self.error = f"{type(error).__name__}: {first[0] if first else ''}"
        warnings.warn(f"torch_compile: compiling the update failed ({self.error}); training goes on without it. "
                      "torch.compile needs a working C++ compiler (g++ or clang) on a CPU; set "
                      "torch_compile: false to silence this.", RuntimeWarning, stacklevel=3)
        self.loss, self.apply_gradients = self._eager
        self.untried = False
