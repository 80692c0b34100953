"""The ``.eth`` spec language: :func:`parse_spec` and :func:`load_spec`.

``parse.py`` holds the Lark grammar's front end (text -> located raw sections,
syntax errors), ``validate.py`` every semantic check (raw sections -> a
:class:`Spec`), ``options.py`` the table of training options, ``dump.py``
the inverse (:func:`dumps`), and ``model.py`` the frozen dataclasses the rest
of ethiplan reads.
"""

from __future__ import annotations

from pathlib import Path

from ethiplan.errors import SpecError
from ethiplan.spec.model import Spec

__all__ = ["Spec", "SpecError", "dumps", "load_spec", "parse_spec"]


def parse_spec(text: str, path: str = "<spec>") -> Spec:
    """Parse and validate spec text; ``path`` names it in error messages.

    Raises:
        SpecError: a syntax error or a semantic one, located in ``text``.
    """
    from ethiplan.spec.parse import parse_sections
    from ethiplan.spec.validate import build_spec

    return build_spec(parse_sections(text, path), path=path, source=text)


def load_spec(path: str | Path) -> Spec:
    """Read, parse and validate a ``.eth`` file.

    Raises:
        SpecError: the file cannot be read, or its text is not a valid spec.
    """
    name = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SpecError(f"cannot read the spec: {exc.strerror or exc}", path=name) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        from ethiplan.errors import SourceLocation

        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        shown = data.decode("utf-8", "replace")  # for the caret line only
        raise SpecError(f"cannot read the spec: not UTF-8 text (byte 0x{data[exc.start]:02x})", path=name,
                        source=shown, location=SourceLocation(line, column)) from None
    return parse_spec(text, name)


def dumps(spec: Spec, *, explicit: bool = False) -> str:
    """The spec as ``.eth`` text; ``parse_spec(dumps(s)) == s``; ``explicit`` writes the defaults too."""
    from ethiplan.spec.dump import dumps as _dumps

    return _dumps(spec, explicit=explicit)
