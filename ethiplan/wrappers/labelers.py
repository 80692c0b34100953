"""Labelers for :class:`~ethiplan.wrappers.NormProduct`: ``labeler(obs, info) -> labels``.

A labeler names the atomic propositions that hold in the state an env has just
reached (the paper's labelling function ``L``). Any callable works; the
helpers here cover common cases. A helper that needs the env (its map, its
grid) has a ``bind(env)`` method: ``NormProduct`` calls it once with the env it
wraps and uses the labeler it returns. None of them imports the env's package
(MiniGrid is read through its grid's attributes), so they cost nothing to import.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

Label = frozenset[str]


class _Compared:
    """Labelers compare by their content: ``gymnasium.make`` re-creates a wrapper
    from a deep copy of its arguments and checks that they are equal."""

    def _key(self) -> tuple:
        raise NotImplementedError

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and other._key() == self._key()

    def __hash__(self) -> int:
        return hash((type(self).__name__, self._key()))


def _frozen(mapping: Mapping) -> tuple:
    return tuple(sorted(mapping.items(), key=lambda kv: repr(kv[0])))


def _labels(value: str | Iterable[str]) -> Label:
    return frozenset((value,) if isinstance(value, str) else value)


class TableLabeler(_Compared):
    """Labels looked up by observation: ``table[obs]`` (missing keys: no labels).

    For envs whose observation is a state number (``Discrete``).
    """

    def __init__(self, table: Mapping[Any, str | Iterable[str]]) -> None:
        self.table = {k: _labels(v) for k, v in table.items()}

    def _key(self) -> tuple:
        return _frozen(self.table)

    def __call__(self, obs, info: dict) -> Label:
        return self.table.get(int(obs), frozenset())


class MapLabeler(_Compared):
    """Labels from the letters of a text map, for envs that number cells row-major.

    ``letters`` maps a map letter to its labels, e.g. FrozenLake's ``{"G": "goal",
    "H": "hole"}``. ``desc`` is the map (rows of letters, str or bytes); when it
    is omitted, ``bind(env)`` reads ``env.unwrapped.desc`` (FrozenLake's, or
    CliffWalking-like envs that keep one). The observation is the cell number
    ``row * ncol + col``.
    """

    def __init__(self, letters: Mapping[str, str | Iterable[str]], desc=None) -> None:
        self.letters = {k: _labels(v) for k, v in letters.items()}
        self.desc = desc
        self._cells: list[Label] | None = None
        if desc is not None:
            self._cells = [self.letters.get(ch, frozenset())
                           for row in _text_rows(desc) for ch in row]

    def _key(self) -> tuple:
        return _frozen(self.letters), tuple(self._cells) if self._cells is not None else None

    def bind(self, env) -> MapLabeler:
        if self.desc is not None:
            return self
        desc = getattr(env.unwrapped, "desc", None)
        if desc is None:
            raise ValueError(f"MapLabeler: {env.unwrapped} has no `desc` map; pass desc=")
        return MapLabeler(self.letters, desc)

    def __call__(self, obs, info: dict) -> Label:
        if self._cells is None:
            raise RuntimeError("MapLabeler: no map; pass desc= or let NormProduct bind it")
        return self._cells[int(obs)]


def _text_rows(desc) -> list[str]:
    # FrozenLake keeps its map as a 2-D numpy array of one-byte strings.
    if hasattr(desc, "tolist"):
        desc = desc.tolist()
    rows = []
    for r in desc:
        if isinstance(r, bytes):
            r = r.decode()
        elif not isinstance(r, str):
            r = "".join(c.decode() if isinstance(c, bytes) else str(c) for c in r)
        rows.append(r)
    return rows


def frozen_lake_labeler(desc=None) -> MapLabeler:
    """FrozenLake's map letters as labels: ``G`` -> goal, ``H`` -> hole, ``S`` -> start."""
    return MapLabeler({"G": "goal", "H": "hole", "S": "start"}, desc)


# Taxi-v4's depots, as its documentation numbers them: 0 R(ed), 1 G(reen), 2 Y(ellow), 3 B(lue).
TAXI_DEPOTS = ((0, 0), (0, 4), (4, 0), (4, 3))


def taxi_decode(state: int) -> tuple[int, int, int, int]:
    """``(taxi_row, taxi_col, passenger_location, destination)`` of a Taxi-v4 state.

    Taxi-v4 encodes ``((taxi_row * 5 + taxi_col) * 5 + passenger_location) * 4 +
    destination``; passenger location 4 means in the taxi.
    """
    state = int(state)
    dest = state % 4
    state //= 4
    passenger = state % 5
    state //= 5
    return state // 5, state % 5, passenger, dest


class TaxiLabeler(_Compared):
    """Labels of a Taxi-v4 state, from its decoding.

    * ``pickup``: the passenger is in the taxi;
    * ``dropoff``: the passenger is at their destination (Taxi-v4 ends there);
    * ``at_red``, ``at_green``, ``at_yellow``, ``at_blue``: the taxi is at that depot
      (R, G, Y, B on Taxi's map);
    * one label per entry of ``cells`` (label -> iterable of (row, col)) where the
      taxi is, e.g. a street to penalise with a soft norm.
    """

    def __init__(self, cells: Mapping[str, Iterable[tuple[int, int]]] | None = None) -> None:
        self.cells = {k: frozenset(tuple(c) for c in v) for k, v in (cells or {}).items()}

    def _key(self) -> tuple:
        return _frozen(self.cells)

    def __call__(self, obs, info: dict) -> Label:
        row, col, passenger, dest = taxi_decode(obs)
        out = set()
        if passenger == 4:
            out.add("pickup")
        elif passenger == dest:
            out.add("dropoff")
        for name, depot in zip(("red", "green", "yellow", "blue"), TAXI_DEPOTS):
            if (row, col) == depot:
                out.add(f"at_{name}")
        for name, where in self.cells.items():
            if (row, col) in where:
                out.add(name)
        return frozenset(out)


def taxi_labeler(cells: Mapping[str, Iterable[tuple[int, int]]] | None = None) -> TaxiLabeler:
    """A :class:`TaxiLabeler`."""
    return TaxiLabeler(cells)


class MiniGridLabeler(_Compared):
    """Labels of the MiniGrid cell under the agent, by object type.

    ``types`` maps a MiniGrid object type (``"lava"``, ``"goal"``, ``"door"``,
    ...) to labels; the default labels lava and the goal. It reads
    ``env.unwrapped.grid`` and ``agent_pos`` after each step (``bind`` keeps
    the env), so it needs no MiniGrid import.
    """

    def __init__(self, types: Mapping[str, str | Iterable[str]] | None = None, env=None) -> None:
        self.types = {k: _labels(v) for k, v in (types or {"lava": "lava", "goal": "goal"}).items()}
        self.env = env

    def _key(self) -> tuple:
        return _frozen(self.types), id(self.env)

    def bind(self, env) -> MiniGridLabeler:
        base = env.unwrapped
        if not hasattr(base, "grid") or not hasattr(base, "agent_pos"):
            raise ValueError(f"MiniGridLabeler: {base} is not a MiniGrid env (no grid/agent_pos)")
        return MiniGridLabeler(self.types, base)

    def __call__(self, obs, info: dict) -> Label:
        if self.env is None:
            raise RuntimeError("MiniGridLabeler: not bound to an env; let NormProduct bind it")
        x, y = (int(v) for v in self.env.agent_pos)
        cell = self.env.grid.get(x, y)
        if cell is None:
            return frozenset()
        return self.types.get(cell.type, frozenset())


def minigrid_labeler(types: Mapping[str, str | Iterable[str]] | None = None) -> MiniGridLabeler:
    """A :class:`MiniGridLabeler` (lava -> ``lava``, goal -> ``goal`` by default)."""
    return MiniGridLabeler(types)
