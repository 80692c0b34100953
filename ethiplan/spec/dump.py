"""A :class:`~ethiplan.spec.model.Spec` back to ``.eth`` text (``loads``/``dumps`` pair).

``parse_spec(dumps(spec)) == spec`` for every valid spec (the round-trip test
checks it on generated specs); training options are written only where they
differ from their defaults.
"""

from __future__ import annotations

from ethiplan.spec.model import Rewards, Spec
from ethiplan.spec.options import defaults


def _quote(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _num(value: float) -> str:
    return repr(float(value))


def dumps(spec: Spec, *, explicit: bool = False) -> str:
    """The spec as text, one section per paragraph, in the README's order.

    With ``explicit`` every setting of the model is written, defaults too, so
    the text means the same model whatever the defaults of a later ethiplan
    (a run folder records it: :func:`ethiplan.runs.create_run`).
    """
    width = max(len(sym) for row in spec.grid.rows for sym in row)
    out = [f"name {_quote(spec.name)}", "", "map {"]
    out += ["  " + " ".join(sym.ljust(width) for sym in row).rstrip() for row in spec.grid.rows]
    out += ["}", ""]
    if spec.start == "random":
        out.append("start random")
    else:
        out.append("start " + " ".join(f"({r}, {c})" for r, c in spec.start))
    out += ["", "labels {"]
    out += [f"  {label.name}: {' '.join(label.regions)}" for label in spec.labels]
    out += ["}", "", f"actions {spec.actions}"]
    out.append("motion deterministic" if spec.motion.deterministic else f"motion slip {_num(spec.motion.slip)}")
    out.append(f"observation {_num(spec.observation.accuracy)} neighbours {spec.observation.neighbours}")
    out += ["", f"task {spec.task.text}"]
    out += [f"hard {h.text}" for h in spec.hard]
    out += [f"soft {s.label} {_num(s.reward)}" for s in spec.soft]
    out += ["", "rewards {", f"  accept {_num(spec.rewards.accept)}", f"  step {_num(spec.rewards.step)}"]
    if explicit or spec.rewards.frontier != Rewards.frontier:
        out.append(f"  frontier {spec.rewards.frontier}")
    out.append("}")
    changed = {k: v for k, v in spec.training.items() if defaults().get(k, object()) != v}
    if changed:
        out += ["", "training {"]
        for key, value in changed.items():
            text = ("true" if value else "false") if isinstance(value, bool) else str(value)
            out.append(f"  {key} {text}")
        out.append("}")
    return "\n".join(out) + "\n"
