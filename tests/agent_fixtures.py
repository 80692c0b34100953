"""Tiny specs for the learner's tests (built in code, no file needed)."""

from __future__ import annotations

from ethiplan.spec import parse_spec

CORRIDOR = """\
name "corridor"
map {
  a . . . b
}
start (0, 2)
labels {
  a: a
  b: b
}
actions 4
motion deterministic
observation 0.9
task G F (a & F b)
rewards {
  accept 1.0
  step -0.01
}
training {
  steps 100
}
"""

GUARDED = """\
name "guarded corridor"
map {
  a . . . b
  . # c # .
  . . . . .
}
start (0, 2)
labels {
  a: a
  b: b
  c: c
}
actions 4
motion deterministic
observation 0.9
task G F (a & F b)
hard G !c
rewards {
  accept 1.0
  step -0.01
}
training {
  steps 100
}
"""


def corridor(text: str = CORRIDOR):
    return parse_spec(text, "corridor.eth")


def guarded():
    return parse_spec(GUARDED, "guarded.eth")
