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


def write_run(folder, text: str, *, aware: bool = False, seed: int = 0, spec_name: str = "spec.eth",
              coordinates: int = 0, moves: bool | None = None, dueling: bool = False):
    """A run folder as `ethiplan train` writes it (spec, config, an untrained policy); returns the product.

    ``coordinates``: the ``obs_coordinates`` octaves of the policy's network (0: none);
    ``moves``: its observation window folds in the moves (``action_inputs``; ``None``: the default);
    ``dueling``: its head has a value and an advantage stream.
    """
    import torch

    from ethiplan.agent.network import NetworkShape, build_network, coordinate_table
    from ethiplan.product.product import build_product, translate_spec
    from ethiplan.spec import options, parse_spec

    s = parse_spec(text, str(folder / "spec.eth"))
    product = build_product(s, translate_spec(s))
    overrides = {"dueling": dueling} if dueling else {}
    if moves is not None:
        overrides["action_inputs"] = moves
    cfg = options.resolve(s.training, None, overrides or None)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "spec.eth").write_text(text)
    (folder / "config.yaml").write_text(options.to_yaml(cfg, {"spec": spec_name}))
    table = coordinate_table(product.pomdp.cells, s.grid.height, s.grid.width, coordinates) if coordinates else None
    shape = NetworkShape(num_cells=product.num_cells, num_label_bits=len(s.label_names),
                         num_actions=product.num_actions, obs_history=cfg.obs_history,
                         label_history=cfg.label_history, obs_hidden=cfg.obs_hidden, label_hidden=cfg.label_hidden,
                         fc_hidden=cfg.fc_hidden, fc_layers=cfg.fc_layers, dueling=cfg.dueling,
                         automaton_states=product.ldgba.num_states if aware else 0,
                         acceptance_sets=product.num_sets if aware else 0,
                         coordinate_features=0 if table is None else table.shape[1],
                         move_slots=product.num_actions + 1 if cfg.action_inputs else 0)
    torch.save({"net": build_network(shape, seed, table).state_dict(), "shape": shape.as_dict()},
               folder / "policy.pt")
    return product


# Two routes from a to b of 5 moves each: along the top row and the right column, or down past c and
# along the bottom row; c is in no formula, so the two tie.
TWO_WAYS = """\
map {
  a . . .
  c # # .
  . . . b
}
start (0, 1)
labels {
  a: a
  b: b
  c: c
}
observation 1.0
task G F (a & F b)
"""
