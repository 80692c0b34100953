"""The exceptions ethiplan raises for bad input.

Library code raises these; the CLI prints them (``str(err)`` is the whole
user-facing message) and exits with a non-zero code. A traceback means a bug.
"""

from __future__ import annotations

from dataclasses import dataclass, field


class EthiplanError(Exception):
    """Base class of every error ethiplan reports to a user."""


@dataclass
class SourceLocation:
    """A 1-based position in a text, and how many characters it spans."""

    line: int
    column: int
    length: int = 1


class SpecError(EthiplanError):
    """A spec file is malformed or inconsistent; formats like a compiler error.

    ``str(err)`` is::

        specs/x.eth:7:21: error: unknown proposition 'goal2'
            task G F goal2
                     ^^^^^
        hint: declared labels: goal, hazard
    """

    def __init__(
        self,
        message: str,
        *,
        path: str = "<spec>",
        source: str | None = None,
        location: SourceLocation | None = None,
        hint: str | None = None,
    ) -> None:
        self.message = message
        self.path = path
        self.source = source
        self.location = location
        self.hint = hint
        super().__init__(self.render())

    @property
    def line(self) -> int | None:
        return self.location.line if self.location else None

    @property
    def column(self) -> int | None:
        return self.location.column if self.location else None

    def render(self) -> str:
        loc = self.location
        head = f"{self.path}:{loc.line}:{loc.column}: " if loc else f"{self.path}: "
        parts = [f"{head}error: {self.message}"]
        if loc and self.source is not None:
            lines = self.source.splitlines()
            if 1 <= loc.line <= len(lines):
                text = lines[loc.line - 1].expandtabs(1)
                parts.append("    " + text)
                width = max(1, min(loc.length, len(text) - loc.column + 1))
                parts.append("    " + " " * (loc.column - 1) + "^" * width)
        if self.hint:
            parts.append(f"hint: {self.hint}")
        return "\n".join(parts)


@dataclass
class LtlSyntaxError(EthiplanError):
    """An LTL formula does not parse.

    ``line``/``column`` are 1-based and relative to the formula text (a spec
    shifts them into the .eth file); ``expected`` lists what could come next.
    """

    message: str
    line: int
    column: int
    length: int = 1
    expected: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        super().__init__(self.message)

    def __str__(self) -> str:
        hint = f" (expected {', '.join(self.expected)})" if self.expected else ""
        return f"{self.line}:{self.column}: {self.message}{hint}"


class RunFolderError(EthiplanError):
    """A run folder is missing, corrupt, or does not match the spec."""


class RunFolderLockedError(RunFolderError):
    """Another process is writing the run folder (it holds the folder's lock); ``pid`` is its process id."""

    def __init__(self, message: str, pid: int | None = None) -> None:
        super().__init__(message)
        self.pid = pid


class ConfigError(EthiplanError):
    """A training option (from a YAML file or the command line) is unknown or invalid."""
class MissingExtraError(EthiplanError):
    """An optional dependency is not installed; the message names the extra to install."""

    def __init__(self, what: str, extra: str, module: str) -> None:
        self.extra = extra
        super().__init__(f"{what} needs {module}, which is not installed: "
                         f"pip install 'ethiplan[{extra}]'")
