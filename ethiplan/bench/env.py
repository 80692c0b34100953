"""Product steps per second: the batched numpy env at N = 1, 64, 1024 and the Gymnasium env.

``python -m ethiplan.bench env [--quick] [--write]``. Actions are uniformly
random physical moves drawn before the clock starts; automatic resets
(violations, the 800-step limit) are part of the measured work. One
"product step" is one copy advanced by one step.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

SPECS = Path(__file__).resolve().parents[2] / "specs"
SCENARIOS = ("scenario1", "scenario2-strong", "scenario2-weak", "scenario3")
SIZES = (1, 64, 1024)


def _load(name: str):
    from ethiplan.compile import compile_spec
    from ethiplan.spec import load_spec

    compiled = compile_spec(load_spec(SPECS / f"{name}.eth"))
    return compiled.spec, compiled.product


def batched_rate(spec, product, num_envs: int, seconds: float) -> float:
    """Product steps/s of :class:`BatchedProductEnv` with ``num_envs`` copies."""
    from ethiplan.envs.batched import BatchedProductEnv

    env = BatchedProductEnv(spec, num_envs=num_envs, seed=0, product=product, random_start=False)
    env.reset()
    rng = np.random.default_rng(0)
    block = rng.integers(0, product.num_physical, size=(256, num_envs))
    steps = 0
    start = time.perf_counter()
    while True:
        for a in block:
            env.step(a)
        steps += len(block)
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps * num_envs / elapsed


def single_rate(spec, product, seconds: float) -> float:
    """Steps/s of the Gymnasium env (one copy, Python ints)."""
    from ethiplan.envs.gym_env import ProductEnv

    env = ProductEnv(spec, product=product, random_start=False)
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, product.num_physical, size=4096).tolist()
    steps = 0
    start = time.perf_counter()
    while True:
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        steps += len(actions)
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps / elapsed


def _fmt(rate: float) -> str:
    return f"{rate / 1e6:.2f} M" if rate >= 1e6 else f"{rate / 1e3:.0f} k"


def run(quick: bool = False) -> str:
    seconds, repeats = (0.3, 1) if quick else (0.7, 3)
    load = os.getloadavg()[0]
    rows = []
    for name in SCENARIOS:
        spec, product = _load(name)
        rates = [max(batched_rate(spec, product, n, seconds) for _ in range(repeats)) for n in SIZES]
        single = max(single_rate(spec, product, seconds) for _ in range(repeats))
        rows.append((name, *rates, single))
    head = "| spec | " + " | ".join(f"batched N={n}" for n in SIZES) + " | gymnasium env |"
    lines = [
        "## Environment throughput",
        "",
        "Product steps per second (one copy advanced one step), random physical actions,",
        f"automatic resets included; best of {repeats} run(s) of {seconds:g} s per cell"
        f"{' (quick)' if quick else ''}; "
        f"load average {load:.1f} when it started (the 2 cores are shared).",
        "",
        head,
        "|" + "---|" * (len(SIZES) + 2),
    ]
    for name, *rates in rows:
        lines.append(f"| {name} | " + " | ".join(f"{_fmt(r)}/s" for r in rates) + " |")
    best = min(r[SIZES.index(1024) + 1] for r in rows)
    goal = "meets" if best >= 5e6 else "misses"
    lines += [
        "",
        f"At N = 1024 the slowest scenario runs {_fmt(best)} steps/s: this {goal} the goal "
        "of 5 M steps/s.",
        "",
        "Reproduce: `python -m ethiplan.bench env` (`--write` stores this in docs/bench-env.md).",
    ]
    return "\n".join(lines)
