"""GitHub Actions workflow commands for ``ethiplan check --format github``.

One ``::error file=F,line=L,col=C,title=T::message`` line per error, so the
error shows on the line of the pull request. The escaping follows GitHub's
toolkit (``@actions/core``, ``command.ts``): ``%``, CR and LF in the message;
additionally ``:`` and ``,`` in property values.
"""

from __future__ import annotations

from ethiplan.errors import EthiplanError, SpecError


def _data(text: str) -> str:
    return text.replace("%", "%25").replace("\r", "%0D").replace("\n", "%0A")


def _prop(text: str) -> str:
    return _data(text).replace(":", "%3A").replace(",", "%2C")


def annotation(err: EthiplanError, path: str, level: str = "error") -> str:
    """The workflow command for one error; ``path`` is the spec (used when the error has no file)."""
    props = {}
    if isinstance(err, SpecError):
        props["file"] = err.path if err.path and not err.path.startswith("<") else path
        if err.location is not None:
            props["line"] = str(err.location.line)
            props["col"] = str(err.location.column)
            if err.location.length > 1:
                props["endColumn"] = str(err.location.column + err.location.length)
        message = err.message + (f"\nhint: {err.hint}" if err.hint else "")
    else:
        props["file"] = path
        message = str(err)
    props["title"] = "ethiplan check"
    head = ",".join(f"{k}={_prop(v)}" for k, v in props.items())
    return f"::{level} {head}::{_data(message)}"
