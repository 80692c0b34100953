"""The recurrent Q-network of the paper's Fig. 1.

The last ``p`` observations (the observed cell, one-hot) run through one LSTM,
the last ``k`` label sets (multi-hot over ``spec.label_names``; a cell with one
label gives the paper's one-hot) through another; their final hidden states are
concatenated, flattened and mapped by fully connected layers to one Q-value
per product action (physical moves, then epsilon-jumps).

Two implementation choices, both exact re-writings of Fig. 1, not approximations:

* A one-hot vector times the LSTM's input matrix is a row of that matrix, so
  the observation LSTM's input projection is an embedding table of the
  ``4 * hidden`` gate pre-activations (one row per cell, plus a padding row for
  the positions before the episode's first observation).
* The LSTM recurrence is written out (``p`` and ``k`` are 3-5 steps): for such
  short sequences and small batches this is about 1.5x faster on a CPU than
  ``torch.nn.LSTM`` (measured: 2.8 vs 3.9 ms per batch-32 update, one thread).

With ``obs_coordinates`` the observed cell also enters through its place on
the map: fixed features of its row and column (scaled to [-1, 1], and their
sines and cosines at a few octaves; :func:`coordinate_table`) times a learnt
matrix are added to its embedding row. A one-hot cell says nothing of its
neighbours, so every cell's values are learnt on their own; the coordinates
let the values of nearby cells start alike. They are the observation's own
information, re-encoded: the agent sees nothing more.

With ``action_inputs`` (``move_slots > 0``) each observation-window entry
folds in the move that led to it (:func:`ethiplan.agent.history.with_moves`):
its cell's embedding row plus a learnt row of the move (slot 0: none, the
episode's first observation and the padding). A vector observation carries
the move's one-hot as more features, into the same linear input layer. The
paper's agent sees no actions; with deterministic motion its moves and
observations together locate it, where noisy observations alone do not.

A wrapped env with vector observations (``Box``, :mod:`ethiplan.agent.sources`)
replaces the embedding by a linear input layer of the same ``4 * hidden``
gate pre-activations (``obs_features > 0``); the rest is the same network.

With ``automaton_aware`` the head also gets the LDGBA state ``q`` (one-hot)
and the accepting frontier (one bit per acceptance set): the ablation the
paper's task-unaware agent is compared with.

With ``dueling`` the head's last hidden layer is split into a value stream
(one output) and an advantage stream (one per action), and the Q-values are
``V + A - mean(A)`` (Wang et al. 2016): the mean Q of a view is its value, and
the advantages fit how the actions differ apart from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class NetworkShape:
    """What the network's sizes depend on: the product and the options."""

    num_cells: int
    num_label_bits: int
    num_actions: int
    obs_history: int
    label_history: int
    obs_hidden: int = 64
    label_hidden: int = 16
    fc_hidden: int = 64
    fc_layers: int = 2
    dueling: bool = False
    """A value and an advantage stream after the shared layers (the last hidden layer split in two),
    combined as ``V + A - mean(A)``; else one linear output of the Q-values."""
    automaton_states: int = 0
    """0 unless automaton-aware: the number of LDGBA states (one-hot q)."""
    acceptance_sets: int = 0
    """Bits of the frontier fed to the head (automaton-aware only)."""
    obs_features: int = 0
    """0: observations are indices ``0..num_cells-1`` (an embedding); else the length of an
    observation vector (a linear input layer)."""
    coordinate_features: int = 0
    """Length of each cell's coordinate features (:func:`coordinate_table`; 0: none)."""
    move_slots: int = 0
    """0: the window holds observations only; else ``num_actions + 1`` (slot 0: no move, slot ``a + 1``:
    action ``a``; the epsilon-actions' slots stay unused, as they add no observation). With vector
    observations the slots' one-hot is the last ``move_slots`` of the ``obs_features``."""

    @property
    def folds_moves(self) -> bool:
        """Whether each cell index carries its move (cell observations with ``move_slots``)."""
        return bool(self.move_slots) and not self.obs_features

    @property
    def env_obs_features(self) -> int:
        """The length of the env's observation vector (``obs_features`` less the moves' one-hot)."""
        return self.obs_features - self.move_slots if self.obs_features else 0

    @property
    def aware(self) -> bool:
        return self.automaton_states > 0

    @property
    def aware_features(self) -> int:
        return self.automaton_states + self.acceptance_sets if self.aware else 0

    def as_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


def _lstm_last(gates_x: torch.Tensor, w_hh: torch.Tensor, hidden: int) -> torch.Tensor:
    """The last hidden state of an LSTM given its input gate pre-activations ``(B, T, 4H)``.

    Gate order i, f, o, g (``torch.nn.LSTM`` uses i, f, g, o: the three sigmoid
    gates first lets one sigmoid call cover them); initial h and c are zero.
    """
    batch = gates_x.shape[0]
    # unbind and split, not slicing: a slice's backward fills a zero tensor of the whole
    # input and copies into it (a third of an update's time at batch 128); these
    # backwards only stack or concatenate the parts' gradients. split_with_sizes and
    # chunk are the native ops Tensor.split wraps in Python: the same views, without
    # the wrapper's cost (about 5 us a call, 16 calls a forward).
    split = [3 * hidden, hidden]
    h = c = None
    for x in gates_x.unbind(1):
        g = x if h is None else torch.addmm(x, h, w_hh)
        gates, cand_in = g.split_with_sizes(split, 1)
        i, f, o = torch.sigmoid(gates).chunk(3, 1)
        cand = i * torch.tanh(cand_in)
        c = cand if c is None else torch.addcmul(cand, f, c)
        h = o * torch.tanh(c)
    if h is None:
        return gates_x.new_zeros(batch, hidden)
    return h


class QNetwork(nn.Module):
    """Q(o_t, l_t, .): observation LSTM + label LSTM -> concat -> MLP -> Q per action."""

    def __init__(self, shape: NetworkShape) -> None:
        super().__init__()
        self.shape = shape
        H, HL = shape.obs_hidden, shape.label_hidden
        self.label_bits = max(1, shape.num_label_bits)
        if shape.obs_features:
            self.obs_gates = nn.Linear(shape.obs_features, 4 * H)
        else:
            # One-hot observation x W_ih + b: an embedding row (cells, then the padding row).
            self.obs_gates = nn.Embedding(shape.num_cells + 1, 4 * H)
        if shape.coordinate_features:
            # Fixed per cell (set by the trainer, saved with the weights); the padding row is 0.
            self.register_buffer("cell_coordinates", torch.zeros(shape.num_cells + 1, shape.coordinate_features))
            self.obs_coordinates = nn.Linear(shape.coordinate_features, 4 * H, bias=False)
        if shape.folds_moves:  # a vector's moves are features of its own
            self.obs_moves = nn.Embedding(shape.move_slots, 4 * H)
        self.obs_w_hh = nn.Parameter(torch.empty(H, 4 * H))
        self.label_gates = nn.Linear(self.label_bits, 4 * HL)
        self.label_w_hh = nn.Parameter(torch.empty(HL, 4 * HL))
        width = H + HL + shape.aware_features
        shared = shape.fc_layers - 1 if shape.dueling and shape.fc_layers > 0 else shape.fc_layers
        layers: list[nn.Module] = []
        for _ in range(shared):
            layers += [nn.Linear(width, shape.fc_hidden), nn.ReLU()]
            width = shape.fc_hidden
        if shape.dueling:
            self.head = nn.Sequential(*layers)
            self.value = _stream(width, shape.fc_hidden, 1, hidden=shape.fc_layers > 0)
            self.advantage = _stream(width, shape.fc_hidden, shape.num_actions, hidden=shape.fc_layers > 0)
        else:
            layers.append(nn.Linear(width, shape.num_actions))
            self.head = nn.Sequential(*layers)
        self.register_buffer("bit_shifts", torch.arange(self.label_bits), persistent=False)
        self._init_lstm()

    def _init_lstm(self) -> None:
        # torch.nn.LSTM's init: U(-1/sqrt(H), 1/sqrt(H)) for every weight and bias.
        extra = ((self.obs_gates.bias, self.shape.obs_hidden),) if self.shape.obs_features else ()
        if self.shape.coordinate_features:  # the coordinates are more inputs of the same LSTM
            extra += ((self.obs_coordinates.weight, self.shape.obs_hidden),)
        if self.shape.folds_moves:  # the move is another input of the same LSTM
            extra += ((self.obs_moves.weight, self.shape.obs_hidden),)
        for weight, hidden in ((self.obs_gates.weight, self.shape.obs_hidden), *extra,
                               (self.obs_w_hh, self.shape.obs_hidden),
                               (self.label_gates.weight, self.shape.label_hidden),
                               (self.label_gates.bias, self.shape.label_hidden),
                               (self.label_w_hh, self.shape.label_hidden)):
            bound = 1.0 / math.sqrt(hidden)
            nn.init.uniform_(weight, -bound, bound)

    def forward(self, obs: torch.Tensor, labels: torch.Tensor, aware: torch.Tensor | None = None) -> torch.Tensor:
        """Q-values ``(B, num_actions)``.

        Args:
            obs: ``(B, p)`` observed cell indices, oldest first; ``num_cells`` is padding
                (with ``move_slots``, each with its move folded in, :func:`~ethiplan.agent.history.with_moves`)
                (``(B, p, obs_features)`` float vectors with ``obs_features``; 0 is padding).
            labels: ``(B, k)`` label codes (bitmasks over the spec's labels), oldest
                first; 0 is padding (only non-empty label sets enter the history).
            aware: ``(B, automaton_states + acceptance_sets)`` float features when
                automaton-aware, else ``None``.
        """
        bits = ((labels.unsqueeze(-1) >> self.bit_shifts) & 1).to(self.obs_gates.weight.dtype)
        return self.forward_bits(obs, bits, aware)

    def forward_bits(self, obs: torch.Tensor, bits: torch.Tensor, aware: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`forward` with the label codes already split into bits ``(B, k, label_bits)``
        (the ONNX export computes them without a shift, which ONNX lacks for int64)."""
        move = None
        if self.shape.folds_moves:
            slots = self.shape.num_cells + 1
            move, obs = torch.div(obs, slots, rounding_mode="floor"), torch.remainder(obs, slots)
        gates = self.obs_gates(obs)
        if move is not None:
            gates = gates + self.obs_moves(move)
        if self.shape.coordinate_features:
            gates = gates + self.obs_coordinates(self.cell_coordinates[obs])
        h_obs = _lstm_last(gates, self.obs_w_hh, self.shape.obs_hidden)
        h_lab = _lstm_last(self.label_gates(bits), self.label_w_hh, self.shape.label_hidden)
        parts = [h_obs, h_lab]
        if self.shape.aware:
            assert aware is not None, "an automaton-aware network needs the automaton features"
            parts.append(aware)
        z = self.head(torch.cat(parts, dim=-1))
        if not self.shape.dueling:
            return z
        # Wang et al. 2016: the mean advantage subtracted, so V and A are identifiable.
        advantage = self.advantage(z)
        return self.value(z) + advantage - advantage.mean(dim=-1, keepdim=True)


def _stream(width: int, hidden_units: int, outputs: int, hidden: bool) -> nn.Sequential:
    """One stream of a dueling head: a hidden layer (when the head has any) and a linear output."""
    if not hidden:
        return nn.Sequential(nn.Linear(width, outputs))
    return nn.Sequential(nn.Linear(width, hidden_units), nn.ReLU(), nn.Linear(hidden_units, outputs))


def coordinate_table(cells, height: int, width: int, octaves: int) -> torch.Tensor:
    """The coordinate features of each cell, ``(len(cells) + 1, 2 + 4 * (octaves - 1))``.

    Row and column scaled to [-1, 1] over the map, then ``sin`` and ``cos`` of
    ``pi 2^j`` times each for ``j < octaves - 1`` (the Fourier features of
    Tancik et al. 2020: the finer octaves tell neighbours apart, the raw
    coordinates give the direction). The last row, the padding symbol's, is 0.
    """
    if octaves < 1:
        raise ValueError(f"coordinate_table: octaves must be >= 1, got {octaves}")
    rc = torch.tensor([[r, c] for r, c in cells], dtype=torch.float64).reshape(-1, 2)
    extent = torch.tensor([max(height - 1, 1), max(width - 1, 1)], dtype=torch.float64)
    x = 2.0 * rc / extent - 1.0
    parts = [x]
    for j in range(octaves - 1):
        angle = math.pi * (2 ** j) * x
        parts += [torch.sin(angle), torch.cos(angle)]
    table = torch.cat(parts, dim=1)
    return torch.cat([table, table.new_zeros(1, table.shape[1])]).float()


def aware_features(q: torch.Tensor, frontier: torch.Tensor, shape: NetworkShape) -> torch.Tensor:
    """One-hot ``q`` and the frontier's bits, ``(B, automaton_states + acceptance_sets)``."""
    one_hot = torch.nn.functional.one_hot(q.long(), shape.automaton_states).float()
    if shape.acceptance_sets == 0:
        return one_hot
    shifts = torch.arange(shape.acceptance_sets, device=frontier.device)
    bits = ((frontier.long().unsqueeze(-1) >> shifts) & 1).float()
    return torch.cat([one_hot, bits], dim=-1)


def masked(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Q-values with invalid actions at -inf, so max/argmax never pick them."""
    return q.masked_fill(~mask, float("-inf"))


def greedy(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The best valid action of each row."""
    return masked(q, mask).argmax(dim=-1)


def build_network(shape: NetworkShape, seed: int, coordinates: torch.Tensor | None = None) -> QNetwork:
    """A freshly initialised network, its weights a function of ``seed`` only.

    ``coordinates`` is the :func:`coordinate_table` of a shape with
    ``coordinate_features``. The global torch generator is forked and restored,
    so no other random state is touched or read.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = QNetwork(shape)
    if shape.coordinate_features:
        if coordinates is None or tuple(coordinates.shape) != tuple(net.cell_coordinates.shape):
            got = None if coordinates is None else tuple(coordinates.shape)
            raise ValueError(f"build_network: the shape needs a coordinate table of shape "
                             f"{tuple(net.cell_coordinates.shape)}, got {got}")
        net.cell_coordinates.copy_(coordinates)
    return net
