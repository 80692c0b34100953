"""A trained policy as ONNX, for a robot without PyTorch (``ethiplan export RUN --onnx``).

The exported graph is the Q-network of ``policy.pt`` (:mod:`ethiplan.agent.network`)
with the action mask applied:

=================  =========  ==========  ==========================================
input              dtype      shape       meaning
=================  =========  ==========  ==========================================
``obs_window``     int64      (B, p)      observed cells, oldest first (cell index
                                          order below); ``num_cells`` pads the
                                          positions before the first observation;
                                          with ``move_encoding`` each entry is
                                          ``cell + slots * (action + 1)``, the action
                                          that led to it (the first observation: none)
``label_window``   int64      (B, k)      label codes, oldest first (bit i =
                                          ``labels[i]``); 0 pads
``q``              int64      (B,)        the LDGBA state (automaton-aware runs only)
``frontier``       int64      (B,)        the accepting frontier, bit j = set j not
                                          yet visited this round (aware runs only)
``action_mask``    bool       (B, A)      the valid actions (the env's
                                          ``info["action_mask"]``: moves always,
                                          an epsilon-jump where q has it)
=================  =========  ==========  ==========================================

Outputs: ``q_values`` float32 ``(B, A)``, -inf where masked, and ``action``
int64 ``(B,)``, their argmax (the greedy policy). :func:`encoding` writes what a
client needs to build the inputs (``policy.json``), including the automaton's
tables for aware runs, so a C++ or Rust client can track ``q`` and the frontier.

The label and frontier bits are computed by integer division, not shifts
(ONNX has no shift for int64), and ``q``'s one-hot by a comparison: the test
checks both against the torch path on random histories.
"""

from __future__ import annotations

from pathlib import Path

from ethiplan.errors import MissingExtraError, RunFolderError

__all__ = ["export_onnx", "encoding", "onnx_module", "FORMAT"]

FORMAT = "ethiplan-policy-onnx/1"


def onnx_module(net, shape):
    """The network with its input encoding and the mask, as one ``torch.nn.Module``."""
    import torch

    class Exported(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net
            self.register_buffer("label_pow", 2 ** torch.arange(net.label_bits, dtype=torch.long), persistent=False)
            self.register_buffer("set_pow", 2 ** torch.arange(max(1, shape.acceptance_sets), dtype=torch.long),
                                 persistent=False)
            self.register_buffer("states", torch.arange(max(1, shape.automaton_states), dtype=torch.long),
                                 persistent=False)

        def _forward(self, obs_window, label_window, action_mask, q=None, frontier=None):
            bits = torch.remainder(torch.div(label_window.unsqueeze(-1), self.label_pow, rounding_mode="floor"), 2)
            aware = None
            if shape.aware:
                parts = [(q.unsqueeze(-1) == self.states).float()]
                if shape.acceptance_sets:
                    fb = torch.remainder(torch.div(frontier.unsqueeze(-1), self.set_pow, rounding_mode="floor"), 2)
                    parts.append(fb.float())
                aware = torch.cat(parts, dim=-1)
            values = self.net.forward_bits(obs_window, bits.float(), aware)
            values = values.masked_fill(~action_mask, float("-inf"))
            return values, values.argmax(dim=-1)

    class Unaware(Exported):
        def forward(self, obs_window, label_window, action_mask):
            return self._forward(obs_window, label_window, action_mask)

    class Aware(Exported):
        def forward(self, obs_window, label_window, q, frontier, action_mask):
            return self._forward(obs_window, label_window, action_mask, q, frontier)

    return (Aware if shape.aware else Unaware)().eval()


def input_names(shape) -> list[str]:
    return ["obs_window", "label_window"] + (["q", "frontier"] if shape.aware else []) + ["action_mask"]


def encoding(spec, product, shape, gamma: float | None = None) -> dict:
    """``policy.json``: everything a client needs to build the inputs and read the outputs."""
    ldgba = product.ldgba
    out = {
        "format": FORMAT,
        "spec": spec.name,
        "inputs": {
            "obs_window": {"dtype": "int64", "shape": ["batch", shape.obs_history],
                           "meaning": "the last p observed cells, oldest first; an epsilon-action adds none"},
            "label_window": {"dtype": "int64", "shape": ["batch", shape.label_history],
                             "meaning": "the last k non-empty label codes, oldest first; a code enters when "
                                        "the agent steps onto a labelled cell whose code differs from the newest"},
            "action_mask": {"dtype": "bool", "shape": ["batch", shape.num_actions],
                            "meaning": "valid actions: every move; epsilon-action j only where q has that jump"},
        },
        "outputs": {
            "q_values": {"dtype": "float32", "shape": ["batch", shape.num_actions],
                         "meaning": "Q-value per action, -inf where masked"},
            "action": {"dtype": "int64", "shape": ["batch"], "meaning": "the greedy action (argmax of q_values)"},
        },
        "obs_history": shape.obs_history,
        "label_history": shape.label_history,
        "cells": [list(c) for c in product.pomdp.cells],
        "cell_padding": product.num_cells,
        "labels": list(spec.label_names),
        "label_padding": 0,
        "cell_labels": [sum(1 << i for i, name in enumerate(spec.label_names) if name in spec.labels_of(c))
                        for c in product.pomdp.cells],
        "actions": [product.action_name(a) for a in range(product.num_actions)],
        "epsilon_targets": list(product.eps_targets),
        "automaton_aware": shape.aware,
    }
    if shape.move_slots:
        out["move_encoding"] = {
            "slots": product.num_cells + 1,
            "rule": "an observed cell enters obs_window as cell + slots * (action + 1), action the index of the "
                    "move that led to it; the episode's first observation enters as its cell, padding as "
                    "cell_padding; an epsilon-action adds no entry",
        }
        out["inputs"]["obs_window"]["meaning"] = ("the last p observed cells, each with the move that led to it "
                                                  "(move_encoding), oldest first; an epsilon-action adds none")
    if gamma is not None:
        out["gamma"] = gamma
    if shape.aware:
        out["inputs"]["q"] = {"dtype": "int64", "shape": ["batch"], "meaning": "the LDGBA state"}
        out["inputs"]["frontier"] = {"dtype": "int64", "shape": ["batch"],
                                     "meaning": "bit j set: acceptance set j not yet visited this round"}
    # The automaton, for clients that track q and the frontier (or the mask) themselves:
    # a move into cell s' reads letter cell_letters[s'] (bit i = aps[i]).
    out["automaton"] = {
        "aps": list(ldgba.aps),
        "cell_letters": [int(x) for x in product.letter],
        "initial": ldgba.initial,
        "succ": [list(r) for r in ldgba.succ],
        "marks": [list(r) for r in ldgba.marks],
        "epsilon": [list(r) for r in ldgba.epsilon],
        "num_sets": ldgba.num_sets,
        "trap": sorted(ldgba.trap),
        "frontier_rule": "initial frontier = 2**num_sets - 1; on a move with marks m: if frontier & m, "
                         "frontier &= ~m and, if that empties it, frontier = (all & ~m) or all",
    }
    return out


def _export(torch, module, args, names, onnx_path: Path) -> None:
    """torch.onnx.export, the TorchScript exporter first: on torch 2.13 it takes about 2 s
    here against about 60 s for the dynamo exporter (which also needs onnxscript), and it
    gives the same graph for this small network; dynamo where the old one is gone."""
    import warnings

    outputs = ["q_values", "action"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            torch.onnx.export(module, args, str(onnx_path), input_names=names, output_names=outputs,
                              dynamic_axes={n: {0: "batch"} for n in names + outputs}, dynamo=False,
                              opset_version=17)
            return
        except (TypeError, NotImplementedError, RuntimeError):
            pass
        try:
            import onnxscript  # noqa: F401
        except ImportError:
            raise MissingExtraError("ethiplan export --onnx with this torch (no TorchScript exporter)",
                                    "onnx", "onnxscript") from None
        batch = torch.export.Dim("batch", min=1)
        program = torch.onnx.export(module, args, input_names=names, output_names=outputs,
                                    dynamic_shapes={n: {0: batch} for n in names}, dynamo=True, verbose=False)
        program.save(str(onnx_path))


def export_onnx(run, onnx_path: str | Path, json_path: str | Path | None = None) -> dict:
    """Write a run folder's policy as ONNX and its encoding as JSON (beside it by default).

    ``run`` is an opened run folder (:func:`ethiplan.runs.open_run`): its spec,
    ``compiled.product``, ``net``, ``shape`` and ``gamma`` are read.

    Returns:
        The encoding written to ``policy.json``.

    Raises:
        RunFolderError: the run folder is missing or corrupt.
        MissingExtraError: torch or onnx is not installed.
    """
    import json

    try:
        import torch
    except ImportError:
        raise MissingExtraError("ethiplan export", "train", "torch") from None
    try:
        import onnx
    except ImportError:
        raise MissingExtraError("ethiplan export --onnx", "onnx", "onnx") from None

    spec, product = run.spec, run.compiled.product
    loaded = run
    net, shape = loaded.net, loaded.shape
    module = onnx_module(net, shape)
    B = 2
    args = [torch.full((B, shape.obs_history), shape.num_cells, dtype=torch.long),
            torch.zeros((B, shape.label_history), dtype=torch.long)]
    if shape.aware:
        args += [torch.zeros(B, dtype=torch.long), torch.zeros(B, dtype=torch.long)]
    args.append(torch.ones((B, shape.num_actions), dtype=torch.bool))
    names = input_names(shape)
    onnx_path = Path(onnx_path)
    try:
        _export(torch, module, tuple(args), names, onnx_path)
    except OSError as exc:
        raise RunFolderError(f"{onnx_path}: cannot write the model: {exc.strerror or exc}") from None
    onnx.checker.check_model(str(onnx_path))
    info = encoding(spec, product, shape, loaded.gamma)
    info["onnx"] = onnx_path.name
    json_path = Path(json_path) if json_path is not None else onnx_path.with_name("policy.json")
    try:
        json_path.write_text(json.dumps(info, indent=1) + "\n", encoding="utf-8")
    except OSError as exc:
        raise RunFolderError(f"{json_path}: cannot write: {exc.strerror or exc}") from None
    return info
