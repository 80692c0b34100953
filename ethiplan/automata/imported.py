"""A spec's task given as a HOA automaton (``task automaton "FILE.hoa"``).

The HOA file carries the task only. The hard norms stay LTL: they are
translated (all together, as one conjunction) and conjoined with the imported
automaton by a synchronous product (:func:`ethiplan.automata.hoa_read.conjoin`).
The product keeps one layer of epsilon-jumps, the task's, so the hard norms'
automaton must have none: that holds for safety norms (``G !x``,
``G (a -> X b)``) and for the recurrence norms the translator makes
deterministic (``G F x``, ``G (a -> F b)``), and fails for persistence-like
norms (``F G x``). Such a spec is refused at the hard norm, with the advice to
put the whole formula into the HOA file.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ethiplan.automata.ldgba import LDGBA
from ethiplan.spec.model import LtlText, Spec

__all__ = ["copy_automaton", "spec_automaton", "with_automaton"]


def with_automaton(spec: Spec, path: str | Path) -> Spec:
    """The spec with its task replaced by the automaton in ``path`` (``--automaton``).

    Raises:
        HoaFormatError: the file does not exist (read later, by :func:`spec_automaton`).
    """
    from ethiplan.automata.hoa_read import HoaFormatError  # noqa: PLC0415

    if not Path(path).is_file():
        raise HoaFormatError("cannot read the automaton: no such file", path=str(path))
    return replace(spec, automaton=str(path), task=LtlText(f'automaton "{path}"', spec.task.span))


def spec_with_automaton_file(spec: Spec, path: str | Path) -> Spec:
    """The spec re-read with its task line replaced by ``task automaton "NAME"`` (``train --automaton``).

    Unlike :func:`with_automaton`, the spec's *text* changes too, so the run
    folder's ``spec.eth`` records the task it was trained on: ``NAME`` is the
    file's name, resolved beside the file now and beside ``spec.eth`` in the run
    folder (where :func:`copy_automaton` puts the copy).

    Raises:
        HoaFormatError: the file does not exist.
        SpecError: the rewritten spec does not parse (it always should).
    """
    from ethiplan.automata.hoa_read import HoaFormatError  # noqa: PLC0415
    from ethiplan.spec import parse_spec  # noqa: PLC0415

    path = Path(path)
    if not path.is_file():
        raise HoaFormatError("cannot read the automaton: no such file", path=str(path))
    if '"' in path.name or "\\" in path.name:
        raise HoaFormatError("the automaton's file name may not hold quotes or backslashes", path=str(path))
    lines = spec.source.split("\n")
    span = spec.task.span
    head = lines[span.line - 1][: span.column - 1]  # "task " and whatever precedes the formula
    tail = lines[span.end_line - 1][span.end_column - 1:]
    lines[span.line - 1: span.end_line] = [f'{head}automaton "{path.name}"{tail}']
    where = Path(path).resolve().parent / Path(spec.path or "spec.eth").name
    return parse_spec("\n".join(lines), str(where))


def copy_automaton(spec: Spec, folder: str | Path) -> Path | None:
    """Copy a ``task automaton`` file into a run folder, at the path the task names.

    The run folder keeps a copy of the spec's text, and its ``task automaton
    "FILE"`` resolves against the folder: with the file beside it, resuming,
    evaluating and exporting the run find the automaton it was trained with.
    Returns the copy (None for an LTL task, or a path that is absolute or leaves
    the folder, which then resolves as it did or not at all).
    """
    import re
    import shutil

    if spec.automaton is None:
        return None
    m = re.match(r'automaton\s*"((?:[^"\\]|\\.)*)"', spec.task.text)
    if not m:
        return None
    name = Path(re.sub(r"\\(.)", r"\1", m.group(1)))
    if name.is_absolute() or ".." in name.parts:
        return None
    target = Path(folder) / name
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(spec.automaton, target)
    return target


def spec_automaton(spec: Spec) -> LDGBA:
    """The LDGBA of an automaton task conjoined with the spec's hard norms.

    Raises:
        HoaFormatError: the HOA file is malformed, names an AP that is not a
            label, or is not limit-deterministic (located in the HOA file).
        SpecError: a hard norm whose automaton needs an epsilon-jump (located
            at the norm).
    """
    from ethiplan.automata.hoa_read import conjoin, load_hoa  # noqa: PLC0415
    from ethiplan.automata.translate import translate  # noqa: PLC0415

    assert spec.automaton is not None, "spec_automaton: an LTL task"
    task = load_hoa(spec.automaton, spec.label_names)
    if not spec.hard:
        return task
    norms = translate(spec.hard_text())
    if norms.num_epsilon:
        culprit = next((h for h in spec.hard if translate(h.text).num_epsilon), spec.hard[0])
        raise spec.error(
            "this hard norm needs an epsilon-jump (its automaton is not deterministic), so it cannot "
            "be conjoined with an imported task automaton",
            culprit.span,
            "with 'task automaton', hard norms must be safety or recurrence properties (G !x, G F x); "
            "otherwise put the whole formula, task and hard norms, into the HOA file and drop the hard norms")
    return conjoin(task, norms, f"(automaton {Path(spec.automaton).name}) & {spec.hard_text()}")
