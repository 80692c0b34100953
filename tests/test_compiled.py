"""torch_compile: the compiled update computes what the eager one does, and a failed compile goes back to eager."""

from __future__ import annotations

import copy

import pytest
import torch

from agent_fixtures import guarded
from ethiplan.agent.train import Trainer
from ethiplan.spec.options import resolve


def trainer(**options) -> Trainer:
    spec = guarded()
    return Trainer(spec, resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "batch": 16,
                                                       "learning_starts": 64, **options}))


def losses(t: Trainer, steps: int) -> list[float]:
    out = []
    for _ in range(steps):
        t.step()
        if t.updates:
            out.append(t.last_loss)
    return out


def test_a_compile_that_fails_warns_and_trains_as_the_eager_run_step_for_step(monkeypatch) -> None:
    eager = losses(trainer(), 60)

    def broken(fn, *args, **kwargs):
        def call(*a, **k):
            raise RuntimeError("no C++ compiler found\nmore detail")
        return call

    monkeypatch.setattr(torch, "compile", broken)
    t = trainer(torch_compile=True)
    assert t.compiler.untried and t.compiler.compiled
    with pytest.warns(RuntimeWarning, match="torch_compile: compiling the update failed .RuntimeError: no C"):
        fallen = losses(t, 60)
    assert not t.compiler.compiled and t.compiler.error == "RuntimeError: no C++ compiler found"
    # The failed update's batch is drawn again: the run is the eager run, loss for loss.
    assert len(eager) > 10 and fallen == eager


def test_an_error_after_the_first_compiled_update_is_raised(monkeypatch) -> None:
    calls = []

    def flaky(fn, *args, **kwargs):
        def call(*a, **k):
            calls.append(1)
            if len(calls) > 2:
                raise RuntimeError("a later failure")
            return fn(*a, **k)
        return call

    monkeypatch.setattr(torch, "compile", flaky)
    t = trainer(torch_compile=True)
    with pytest.raises(RuntimeError, match="a later failure"):
        losses(t, 60)


@pytest.mark.slow
def test_the_compiled_update_computes_the_eager_one() -> None:
    """Both from the same weights on the same batches: losses and weights agree to float precision."""
    pytest.importorskip("torch._inductor")
    eager = trainer(self_imitation=1.0)
    compiled = trainer(self_imitation=1.0, torch_compile=True)
    for _ in range(40):
        eager.step()
    compiled.load_state_dict(copy.deepcopy(eager.state_dict()))
    compiled.found_clean_policy = eager.found_clean_policy = True  # the self-imitation term's graph too
    for _ in range(30):
        rng = copy.deepcopy(eager.rng.bit_generator.state)
        compiled.rng.bit_generator.state = rng
        a, b = eager.update(), compiled.update()
        assert b == pytest.approx(a, rel=1e-4, abs=1e-6)
    assert compiled.compiler.compiled and compiled.compiler.error is None
    for p, q in zip(eager.net.parameters(), compiled.net.parameters()):
        assert torch.allclose(p, q, rtol=1e-4, atol=1e-5)


def test_each_compiled_trainer_starts_from_an_empty_in_memory_cache(monkeypatch) -> None:
    """Dynamo's guards hold each trainer's own objects; without a reset a process's ninth run would pass
    Dynamo's recompile limit and train eagerly without a word."""
    resets = []
    monkeypatch.setattr(torch.compiler, "reset", lambda: resets.append(1))
    monkeypatch.setattr(torch, "compile", lambda fn, *a, **k: fn)
    trainer(torch_compile=True)
    trainer(torch_compile=True)
    trainer()
    assert len(resets) == 2
