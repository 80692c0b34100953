"""ONNX export: onnxruntime gives torch's Q-values and greedy actions on random histories."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")
torch = pytest.importorskip("torch")

from ethiplan.agent.network import aware_features, greedy, masked  # noqa: E402
from ethiplan.cli import app  # noqa: E402
from tests.agent_fixtures import GUARDED, write_run  # noqa: E402

# persistence-like task: the automaton has an epsilon-jump, so the mask matters
JUMPY = GUARDED.replace("task G F (a & F b)", "task F G b | G F a")


def make_run(folder: Path, text: str, aware: bool, coordinates: int = 0, moves: bool = False,
             dueling: bool = False) -> tuple[Path, object]:
    return folder, write_run(folder, text, aware=aware, seed=3, spec_name="x.eth", coordinates=coordinates,
                             moves=moves, dueling=dueling)


@pytest.mark.parametrize("aware, coordinates, moves, dueling",
                         [(False, 0, False, False), (True, 0, False, False), (False, 3, False, False),
                          (False, 3, True, False), (False, 0, True, True)],
                         ids=["task-unaware", "automaton-aware", "cell-coordinates", "action-inputs", "dueling"])
def test_onnx_matches_torch_on_random_histories(tmp_path: Path, aware: bool, coordinates: int, moves: bool,
                                                dueling: bool) -> None:
    import onnxruntime as ort

    from ethiplan.agent.checkpoint import load_policy

    run, product = make_run(tmp_path / "run", JUMPY, aware, coordinates, moves, dueling)
    assert product.num_actions > product.num_physical  # an epsilon-action to mask
    out = tmp_path / "policy.onnx"
    res = CliRunner().invoke(app, ["export", str(run), "--onnx", str(out)])
    assert res.exit_code == 0, res.output
    named = CliRunner().invoke(app, ["export", "--run", str(run), "--onnx", str(tmp_path / "named.onnx"),
                                     "--json", str(tmp_path / "named.json")])
    assert named.exit_code == 0, named.output
    named_info = json.loads((tmp_path / "named.json").read_text())
    assert named_info.pop("onnx") == "named.onnx"
    assert named_info == {k: v for k, v in json.loads((tmp_path / "policy.json").read_text()).items() if k != "onnx"}
    info = json.loads((tmp_path / "policy.json").read_text())
    net, shape = load_policy(run)
    assert shape.dueling is dueling
    assert shape.coordinate_features == (10 if coordinates else 0)
    n = 1000
    rng = np.random.default_rng(0)
    obs = rng.integers(0, (shape.num_cells + 1) * max(1, shape.move_slots), (n, shape.obs_history))
    labels = rng.integers(0, 1 << shape.num_label_bits, (n, shape.label_history))
    z = rng.integers(0, product.num_z, n)
    mask = product.mask[z]
    feeds = {"obs_window": obs, "label_window": labels, "action_mask": mask}
    aware_t = None
    if aware:
        feeds["q"], feeds["frontier"] = z // product.num_frontiers, z % product.num_frontiers
        zt = torch.as_tensor(z)
        aware_t = aware_features(zt // product.num_frontiers, zt % product.num_frontiers, shape)
    session = ort.InferenceSession(str(out))
    assert [i.name for i in session.get_inputs()] == list(feeds) if not aware else \
        [i.name for i in session.get_inputs()] == ["obs_window", "label_window", "q", "frontier", "action_mask"]
    q_onnx, action_onnx = session.run(["q_values", "action"], feeds)
    with torch.no_grad():
        q_torch = net(torch.as_tensor(obs), torch.as_tensor(labels), aware_t)
        want = greedy(q_torch, torch.as_tensor(mask)).numpy()
        q_torch = masked(q_torch, torch.as_tensor(mask)).numpy()
    assert (action_onnx == want).all()
    assert (np.isinf(q_onnx) == ~mask).all() and (np.isinf(q_torch) == ~mask).all()
    np.testing.assert_allclose(q_onnx[mask], q_torch[mask], atol=1e-5, rtol=0)
    assert info["actions"][:4] == ["up", "down", "left", "right"] and info["actions"][4].startswith("epsilon->")
    assert info["labels"] == ["a", "b", "c"] and info["cell_padding"] == product.num_cells
    assert len(info["cells"]) == product.num_cells and info["automaton_aware"] is aware
    assert set(info["inputs"]) == set(feeds)
    assert ("move_encoding" in info) is moves
    if moves:
        assert info["move_encoding"]["slots"] == product.num_cells + 1


def test_export_errors(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["export", str(tmp_path / "nope"), "--onnx", str(tmp_path / "p.onnx")])
    assert res.exit_code == 2 and "no such run folder" in res.stderr
    res = CliRunner().invoke(app, ["export", "--run", str(tmp_path / "nope"), "--onnx", str(tmp_path / "p.onnx")])
    assert res.exit_code == 2 and "no such run folder" in res.stderr
    res = CliRunner().invoke(app, ["export", "--onnx", str(tmp_path / "p.onnx")])
    assert res.exit_code == 2 and "which run?" in res.stderr
    res = CliRunner().invoke(app, ["export", "a", "--run", "b", "--onnx", str(tmp_path / "p.onnx")])
    assert res.exit_code == 2 and "two run folders" in res.stderr
