"""Run the benchmarks: ``python -m ethiplan.bench [--quick] [--write] [TOPIC...]``."""

from __future__ import annotations

import argparse
import importlib
import os
import platform
import sys
from pathlib import Path

from ethiplan.bench import SLOW_TOPICS, TOPICS

# Benchmark-only extras (`pip install ethiplan[peers]`): a topic that needs a missing one is skipped.
OPTIONAL = ("stable_baselines3", "sb3_contrib")


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ethiplan.bench", description=__doc__)
    parser.add_argument("topics", nargs="*",
                        help="topics to run (ltl, env, train, shield, sweep, scale, peers); default all but peers")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, for a smoke run")
    parser.add_argument("--write", action="store_true", help="write docs/benchmarks.md")
    args = parser.parse_args(argv)
    wanted = [f"ethiplan.bench.{t}" for t in args.topics] or [t for t in TOPICS if t not in SLOW_TOPICS]
    sections = []
    for name in wanted:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name == name:
                print(f"(skipping {name}: not written yet)", file=sys.stderr)
                continue
            raise
        try:
            section = module.run(quick=args.quick)
        except ModuleNotFoundError as err:
            if err.name in OPTIONAL:  # a benchmark-only extra that is not installed
                print(f"(skipping {name}: {err})", file=sys.stderr)
                continue
            raise
        print(section, flush=True)
        sections.append((name.rsplit(".", 1)[1], section))
    if args.write:
        docs = Path(__file__).resolve().parents[2] / "docs"
        docs.mkdir(exist_ok=True)
        for topic, section in sections:
            (docs / f"bench-{topic}.md").write_text(
                f"<!-- written by `python -m ethiplan.bench --write {topic}` -->\n"
                f"Machine: {machine()}\n\n{section}\n"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
