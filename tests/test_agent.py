"""The learner's parts: network shapes and masking, histories, replay sampling, targets."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agent_fixtures import corridor
from ethiplan.errors import ConfigError
from ethiplan.spec.options import TrainingOptions, load_yaml, resolve
from ethiplan.agent.history import Histories, push_labels, push_observations
from ethiplan.agent.network import NetworkShape, aware_features, build_network, greedy, masked
from ethiplan.agent.replay import Batch, Replay


def shape(**kw) -> NetworkShape:
    base = dict(num_cells=10, num_label_bits=3, num_actions=5, obs_history=5, label_history=3)
    base.update(kw)
    return NetworkShape(**base)


# -- network ----------------------------------------------------------------


def test_network_output_shape_and_padding_inputs() -> None:
    s = shape()
    net = build_network(s, seed=0)
    obs = torch.tensor([[10, 10, 10, 10, 3], [1, 2, 3, 4, 5]])  # 10 = padding
    labels = torch.tensor([[0, 0, 0], [0, 1, 6]])  # 0 = padding, 6 = {label1, label2}
    q = net(obs, labels)
    assert q.shape == (2, 5)
    assert torch.isfinite(q).all()
    assert not torch.allclose(q[0], q[1])


def test_network_lstm_matches_torch_lstm_on_one_hot_inputs() -> None:
    """The written-out recurrence with an embedding is Fig. 1's LSTM on one-hot vectors."""
    s = shape(obs_hidden=7)
    net = build_network(s, seed=3)
    ref = torch.nn.LSTM(s.num_cells + 1, 7, batch_first=True)
    with torch.no_grad():
        # ethiplan's gate order is i, f, o, g; torch's is i, f, g, o
        perm = torch.cat([torch.arange(0, 14), torch.arange(21, 28), torch.arange(14, 21)])
        ref.weight_ih_l0.copy_(net.obs_gates.weight.T[perm])
        ref.weight_hh_l0.copy_(net.obs_w_hh.T[perm])
        ref.bias_ih_l0.zero_()
        ref.bias_hh_l0.zero_()
    obs = torch.tensor([[10, 10, 2, 3, 4], [0, 9, 9, 1, 5]])
    one_hot = torch.nn.functional.one_hot(obs, s.num_cells + 1).float()
    _, (h_ref, _) = ref(one_hot)
    from ethiplan.agent.network import _lstm_last

    h = _lstm_last(net.obs_gates(obs), net.obs_w_hh, 7)
    assert torch.allclose(h, h_ref[0], atol=1e-6)


@pytest.mark.parametrize("fc_layers", [0, 1, 2])
def test_a_dueling_head_is_its_value_plus_its_advantages_less_their_mean(fc_layers: int) -> None:
    s = shape(fc_layers=fc_layers, dueling=True)
    net = build_network(s, seed=2)
    hidden = [m for m in net.head if isinstance(m, torch.nn.Linear)]
    assert len(hidden) == max(0, fc_layers - 1)  # the last hidden layer is each stream's own
    assert len([m for m in net.value if isinstance(m, torch.nn.Linear)]) == (2 if fc_layers else 1)
    obs = torch.tensor([[10, 10, 2, 3, 4], [0, 9, 9, 1, 5], [1, 1, 1, 1, 1]])
    labels = torch.tensor([[0, 0, 1], [0, 1, 6], [2, 4, 1]])
    shared = []  # the shared layers' output, as the forward computes it
    net.head.register_forward_hook(lambda module, inputs, output: shared.append(output.detach()))
    q = net(obs, labels)
    with torch.no_grad():
        value, advantage = net.value(shared[0]), net.advantage(shared[0])
    assert value.shape == (3, 1) and advantage.shape == (3, s.num_actions)
    torch.testing.assert_close(q, value + advantage - advantage.mean(dim=1, keepdim=True))
    torch.testing.assert_close(q.mean(dim=1, keepdim=True), value)  # the value is the mean Q
    (q * torch.arange(1.0, 1.0 + s.num_actions)).sum().backward()  # both streams learn
    assert net.value[-1].weight.grad.abs().sum() > 0 and net.advantage[-1].weight.grad.abs().sum() > 0


def test_the_default_head_is_unchanged_by_the_dueling_field() -> None:
    """Without the option the network's modules and weights are those of a shape before it existed."""
    plain = build_network(shape(), seed=4)
    assert not hasattr(plain, "value") and not hasattr(plain, "advantage")
    assert [type(m).__name__ for m in plain.head] == ["Linear", "ReLU", "Linear", "ReLU", "Linear"]
    other = build_network(shape(dueling=False), seed=4)
    for (name, a), (_, b) in zip(plain.state_dict().items(), other.state_dict().items()):
        assert torch.equal(a, b), name


def test_same_seed_same_weights_and_global_rng_untouched() -> None:
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = build_network(shape(), seed=5)
    after = torch.rand(1)
    b = build_network(shape(), seed=5)
    c = build_network(shape(), seed=6)
    assert torch.equal(before, after)  # building a network does not consume the global generator
    for (ka, va), (_, vb), (_, vc) in zip(a.state_dict().items(), b.state_dict().items(), c.state_dict().items()):
        assert torch.equal(va, vb), ka
    assert any(not torch.equal(va, vc) for va, vc in zip(a.state_dict().values(), c.state_dict().values()))


def test_masked_actions_are_never_chosen() -> None:
    q = torch.tensor([[5.0, 1.0, 9.0], [0.0, -1.0, -2.0]])
    mask = torch.tensor([[True, True, False], [False, True, True]])
    assert greedy(q, mask).tolist() == [0, 1]
    m = masked(q, mask)
    assert m[0, 2] == float("-inf") and m[1, 0] == float("-inf")
    assert m.max(dim=1).values.tolist() == [5.0, -1.0]


def test_automaton_aware_network_takes_q_and_frontier() -> None:
    s = shape(automaton_states=3, acceptance_sets=2)
    net = build_network(s, seed=0)
    feats = aware_features(torch.tensor([0, 2]), torch.tensor([3, 1]), s)
    assert feats.tolist() == [[1, 0, 0, 1, 1], [0, 0, 1, 1, 0]]
    q = net(torch.zeros(2, 5, dtype=torch.long), torch.zeros(2, 3, dtype=torch.long), feats)
    assert q.shape == (2, 5)
    with pytest.raises(AssertionError):
        net(torch.zeros(2, 5, dtype=torch.long), torch.zeros(2, 3, dtype=torch.long))


# -- histories --------------------------------------------------------------


def test_observation_window_shifts_and_epsilon_keeps_it() -> None:
    w = np.array([[9, 9, 1], [4, 5, 6]])
    out = push_observations(w, np.array([2, 7]), where=np.array([True, False]))
    assert out.tolist() == [[9, 1, 2], [4, 5, 6]]


def test_label_history_keeps_last_k_distinct_nonempty_labels() -> None:
    w = np.zeros((1, 3), dtype=np.int64)
    seen = []
    for code in [0, 1, 1, 0, 0, 1, 2, 2, 0, 4, 1]:
        w = push_labels(w, np.array([code]))
        seen.append(w[0].tolist())
    assert seen[0] == [0, 0, 0]  # empty labels never enter; padding stays
    assert seen[1] == [0, 0, 1]
    assert seen[2] == seen[3] == seen[4] == seen[5] == [0, 0, 1]  # the same label again: no entry
    assert seen[6] == [0, 1, 2]
    assert seen[9] == [1, 2, 4]
    assert seen[10] == [2, 4, 1]  # the oldest falls out


def test_histories_restart_only_finished_copies() -> None:
    h = Histories(2, p=3, k=2, num_cells=9)
    h.reset(np.array([4, 5]))
    assert h.obs.tolist() == [[9, 9, 4], [9, 9, 5]]
    h.obs, h.labels = h.advance(np.array([1, 2]), np.array([1, 2]), np.array([False, False]))
    h.restart(np.array([1]), np.array([0, 8]))
    assert h.obs.tolist() == [[9, 4, 1], [9, 9, 8]]
    assert h.labels.tolist() == [[0, 1], [0, 0]]


# -- replay -----------------------------------------------------------------


def filled_replay(T=8, N=2, ended_at=(), terminated_at=()) -> Replay:
    r = Replay(T * N, N, p=2, k=1, num_actions=3)
    for t in range(T):
        end = np.array([(t, e) in ended_at for e in range(N)])
        term = np.array([(t, e) in terminated_at for e in range(N)])
        r.add(np.array([[t, t]] * N), np.zeros((N, 1)), np.zeros(N), np.arange(N),
              np.array([1.0 + t + 100 * e for e in range(N)]), term, end | term,
              np.array([[t, t + 1]] * N), np.zeros((N, 1)), np.zeros(N), np.ones((N, 3), dtype=bool))
    return r


def test_replay_one_step_samples_are_stored_transitions() -> None:
    r = filled_replay()
    b = r.sample(64, np.random.default_rng(0), n_step=1, gamma=0.9)
    t = b.obs[:, 0].astype(int)
    e = b.action.astype(int)
    assert np.allclose(b.ret, 1.0 + t + 100 * e)
    assert np.allclose(b.discount, 0.9)
    assert (b.next_obs[:, 1] == t + 1).all()
    assert r.size == 16


def test_replay_n_step_folds_rewards_and_stops_at_episode_ends() -> None:
    # copy 0: the episode is truncated after step 2; copy 1 terminates (trap) after step 3
    r = filled_replay(ended_at={(2, 0)}, terminated_at={(3, 1)})
    g = 0.5
    b = r.sample(400, np.random.default_rng(1), n_step=3, gamma=g)
    for i in range(400):
        t, e = int(b.obs[i, 0]), int(b.action[i])
        rew = [1.0 + s + 100 * e for s in range(8)]
        ends = {2} if e == 0 else {3}
        m = 3
        for j in range(3):
            if t + j in ends:
                m = j + 1
                break
        want = sum(g**j * rew[t + j] for j in range(m))
        assert b.ret[i] == pytest.approx(want)
        terminal = e == 1 and t + m - 1 == 3
        assert b.discount[i] == pytest.approx(0.0 if terminal else g**m)
        assert int(b.next_obs[i, 1]) == t + m  # the bootstrap state is the end of step t+m-1
    assert int(b.obs[:, 0].max()) <= 8 - 3  # every sample has its n steps written


def filled_prioritized(T=8, N=2) -> Replay:
    r = Replay(T * N, N, p=2, k=1, num_actions=3, priorities=True)
    for t in range(T):
        r.add(np.array([[t, t]] * N), np.zeros((N, 1)), np.zeros(N), np.arange(N),
              np.array([1.0 + t + 100 * e for e in range(N)]), np.zeros(N, bool), np.zeros(N, bool),
              np.array([[t, t + 1]] * N), np.zeros((N, 1)), np.zeros(N), np.ones((N, 3), dtype=bool))
    return r


def test_prioritized_replay_draws_steps_in_proportion_to_their_priorities() -> None:
    T, N = 8, 2
    r = filled_prioritized(T, N)
    rows, cols = np.meshgrid(np.arange(T), np.arange(N), indexing="ij")
    prio = np.arange(1, T * N + 1, dtype=np.float64).reshape(T, N)
    r.set_priorities((rows.ravel(), cols.ravel()), prio.ravel())
    draws = 40_000
    b = r.sample(draws, np.random.default_rng(0), n_step=3, gamma=0.9, beta=0.5)
    # Only starts with their n steps written (t <= T - 3), in proportion to their priorities.
    held = prio[:T - 2]
    want = held / held.sum()
    t, e = b.obs[:, 0].astype(int), b.action.astype(int)
    assert t.max() <= T - 3
    seen = np.zeros_like(held)
    np.add.at(seen, (t, e), 1)
    sd = np.sqrt(want * (1 - want) / draws)
    assert (np.abs(seen / draws - want) < 5 * sd).all()
    # The batch's slots are the drawn steps; weights (N P)^-beta over the batch's largest.
    assert (b.slots[0] == t).all() and (b.slots[1] == e).all()
    w = (held.size * want[t, e]) ** -0.5
    assert np.allclose(b.weights, w / w.max())
    # A new step gets the largest priority given so far.
    r.add(np.array([[T, T]] * N), np.zeros((N, 1)), np.zeros(N), np.arange(N), np.zeros(N), np.zeros(N, bool),
          np.zeros(N, bool), np.array([[T, T + 1]] * N), np.zeros((N, 1)), np.zeros(N), np.ones((N, 3), bool))
    assert (r.priority[T % r.T] == prio.max()).all()


def test_prioritized_replay_checkpoints_its_priorities_and_uniform_sampling_is_unchanged() -> None:
    r = filled_prioritized()
    r.set_priorities((np.array([1, 2]), np.array([0, 1])), np.array([7.0, 9.0]))
    restored = Replay(16, 2, p=2, k=1, num_actions=3, priorities=True)
    restored.load_state_dict(r.state_dict())
    assert np.array_equal(restored.priority, r.priority) and restored.max_priority == 9.0
    a = r.sample(32, np.random.default_rng(3), n_step=2, gamma=0.9, beta=1.0)
    b = restored.sample(32, np.random.default_rng(3), n_step=2, gamma=0.9, beta=1.0)
    assert np.array_equal(a.ret, b.ret) and np.array_equal(a.weights, b.weights)
    # A checkpoint without priorities: every held step alike. Without beta the draw is uniform,
    # the same as a ring without priorities from the same generator.
    plain = filled_replay()
    restored.load_state_dict(plain.state_dict())
    assert (restored.priority == 1.0).all()
    u = restored.sample(32, np.random.default_rng(5), n_step=2, gamma=0.9)
    v = plain.sample(32, np.random.default_rng(5), n_step=2, gamma=0.9)
    assert u.weights is None and u.slots is None and np.array_equal(u.ret, v.ret)
    with pytest.raises(ValueError, match="priorities"):
        plain.sample(4, np.random.default_rng(0), beta=0.5)


def test_replay_ring_overwrites_oldest() -> None:
    r = Replay(4, 1, p=1, k=1, num_actions=2)
    for t in range(10):
        r.add(np.array([[t]]), np.zeros((1, 1)), np.zeros(1), np.zeros(1), np.array([float(t)]), np.zeros(1, bool),
              np.zeros(1, bool), np.array([[t + 1]]), np.zeros((1, 1)), np.zeros(1), np.ones((1, 2), bool))
    b = r.sample(200, np.random.default_rng(0), n_step=1, gamma=0.9)
    assert set(b.ret.astype(int).tolist()) == {6, 7, 8, 9}


def test_replay_keeps_each_steps_start_mask_and_rebuilds_it_for_an_older_checkpoint() -> None:
    # Step t of copy e: valid actions {t % 3, e}; the next state's are step t+1's; copy 1's episode ends
    # after step 3, so its step 4 starts a new episode.
    T, N, A = 6, 2, 3
    start = lambda t: np.array([[a in (t % 3, e) for a in range(A)] for e in range(N)])  # noqa: E731
    r = Replay(T * N, N, p=1, k=1, num_actions=A)
    for t in range(9):
        ended = np.array([False, t == 3])
        nxt = start(t + 1)
        r.add(np.array([[t]] * N), np.zeros((N, 1)), np.zeros(N), np.arange(N), np.zeros(N), np.zeros(N, bool),
              ended, np.array([[t + 1]] * N), np.zeros((N, 1)), np.zeros(N), nxt, mask=start(t))
    b = r.sample(200, np.random.default_rng(0), n_step=1, gamma=0.9)
    want = np.stack([start(int(t))[int(e)] for t, e in zip(b.obs[:, 0], b.action)])
    assert (b.mask == want).all()
    # A checkpoint written before the ring kept masks: each step's start mask is the previous step's
    # next mask, except after an episode end and for the oldest step held (every action then).
    state = {k: v for k, v in r.state_dict().items() if k != "mask"}
    old = Replay(T * N, N, p=1, k=1, num_actions=A)
    old.load_state_dict(state)
    for t in range(9 - T, 9):
        for e in range(N):
            known = t > 9 - T and not (e == 1 and t == 4)
            assert (old.mask[t % T, e] == (start(t)[e] if known else np.ones(A, bool))).all()


# -- targets ----------------------------------------------------------------


def test_double_dqn_targets_hand_computed() -> None:
    from ethiplan.agent.train import Trainer

    spec = corridor()
    cfg = resolve(spec.training, None, {"num_envs": 2, "device": "cpu"})
    t = Trainer(spec, cfg)
    eval_q = torch.tensor([[1.0, 5.0, 3.0], [2.0, 0.0, 9.0]])
    target_q = torch.tensor([[10.0, 20.0, 30.0], [40.0, 50.0, 60.0]])
    t._q = lambda net, obs, labels, z: eval_q if net is t.net else target_q
    rows = np.zeros((2, 1), dtype=np.int64)  # the networks are replaced: any windows will do
    b = Batch(obs=rows, labels=rows, z=rows[:, 0], action=np.array([0, 1]), ret=np.array([1.0, 0.5]),
              discount=np.array([0.9, 0.0]), next_obs=rows, next_labels=rows, next_z=rows[:, 0],
              next_mask=np.array([[True, True, True], [True, True, False]]))
    _, y = t.targets(b)
    # Double DQN: Q_e picks (1; 0 since action 2 is masked), Q_t values them (20; 40)
    assert y.tolist() == pytest.approx([1.0 + 0.9 * 20.0, 0.5])
    t.cfg = resolve(spec.training, None, {"num_envs": 2, "device": "cpu", "double_dqn": False})
    _, y = t.targets(b)
    assert y.tolist() == pytest.approx([1.0 + 0.9 * 30.0, 0.5])  # max over Q_t's valid actions


# -- configuration ----------------------------------------------------------


def test_config_resolution_order_and_errors(tmp_path) -> None:
    spec = corridor()
    f = tmp_path / "c.yaml"
    f.write_text("batch: 64\nn_step: 2\nlearning_rate: 0.0005\n")
    cfg = resolve(spec.training, load_yaml(f), {"batch": 16, "seed": None})
    assert (cfg.batch, cfg.n_step, cfg.learning_rate, cfg.steps) == (16, 2, 0.0005, 100)
    f.write_text("bach: 64\n")
    with pytest.raises(ConfigError, match="unknown training option 'bach'.*batch"):
        load_yaml(f)
    f.write_text("gamma: 2\n")
    with pytest.raises(ConfigError, match=r"gamma.*in \[0, 1\]"):
        load_yaml(f)
    f.write_text("- 1\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_yaml(f)
    with pytest.raises(ConfigError, match="device"):
        resolve(None, None, {"device": "tpu"})


def test_epsilon_schedule() -> None:
    cfg = TrainingOptions(epsilon_start=1.0, epsilon_end=0.1, epsilon_decay_steps=100)
    assert [round(cfg.epsilon_at(s), 6) for s in (0, 50, 100, 1000)] == [1.0, 0.55, 0.1, 0.1]
    cfg = TrainingOptions(episodes=10, steps=100, max_env_steps=0, epsilon_decay_steps=0)
    assert cfg.epsilon_steps == 500


def test_replay_terminal_value_is_added_after_a_violation_only() -> None:
    r = filled_replay(terminated_at={(3, 1)})
    g, v = 0.5, -0.2
    plain = r.sample(300, np.random.default_rng(2), n_step=2, gamma=g)
    trap = r.sample(300, np.random.default_rng(2), n_step=2, gamma=g, terminal_value=v)
    terminal = plain.discount == 0
    assert terminal.any() and (~terminal).any()
    m = np.where(plain.obs[:, 0] == 3, 1, 2)  # a window starting at the violation folds 1 step
    assert np.allclose(trap.ret[terminal], plain.ret[terminal] + g ** m[terminal] * v)
    assert np.allclose(trap.ret[~terminal], plain.ret[~terminal])


def test_trap_value_is_the_step_cost_forever() -> None:
    from ethiplan.agent.train import Trainer
    
    spec = corridor()
    cfg = resolve(spec.training, None, {"num_envs": 2, "device": "cpu", "gamma": 0.9})
    t = Trainer(spec, cfg)
    assert t.trap_value == pytest.approx(-0.01 / (1 - 0.9))
    t.cfg = resolve(spec.training, None, {"num_envs": 2, "device": "cpu", "absorbing_trap": False})
    assert t.trap_value == 0.0


# -- cell coordinates (obs_coordinates) --------------------------------------


def test_coordinate_table_is_the_scaled_row_and_column_and_their_octaves() -> None:
    import math

    from ethiplan.agent.network import coordinate_table

    cells = [(0, 0), (0, 4), (2, 1), (1, 3)]
    table = coordinate_table(cells, 3, 5, 3)
    assert table.shape == (len(cells) + 1, 10)
    assert (table[-1] == 0).all()  # the padding symbol's row
    for row, (r, c) in zip(table.tolist(), cells):
        y, x = 2 * r / 2 - 1, 2 * c / 4 - 1
        want = [y, x]
        for j in range(2):
            a = math.pi * 2 ** j
            want += [math.sin(a * y), math.sin(a * x), math.cos(a * y), math.cos(a * x)]
        assert row == pytest.approx(want, abs=1e-6)
    assert coordinate_table(cells, 3, 5, 1).shape == (5, 2)
    with pytest.raises(ValueError, match="octaves"):
        coordinate_table(cells, 3, 5, 0)


def test_coordinates_add_a_linear_map_of_the_cells_features_to_its_embedding_row() -> None:
    """Q with coordinates is Q of the plain network whose embedding rows add W x features (an exact rewrite)."""
    from ethiplan.agent.network import coordinate_table

    cells = [(r, c) for r in range(2) for c in range(5)]
    table = coordinate_table(cells, 2, 5, 2)
    assert table.shape[1] == 6
    with_coords = build_network(shape(coordinate_features=6), seed=4, coordinates=table)
    plain = build_network(shape(), seed=4)
    state = {k: v for k, v in with_coords.state_dict().items() if k not in ("cell_coordinates", "obs_coordinates.weight")}
    with torch.no_grad():
        state["obs_gates.weight"] = state["obs_gates.weight"] + table @ with_coords.obs_coordinates.weight.T
    plain.load_state_dict(state)
    obs = torch.tensor([[10, 10, 2, 3, 4], [0, 9, 9, 1, 5]])
    labels = torch.tensor([[0, 0, 1], [0, 2, 6]])
    assert torch.allclose(with_coords(obs, labels), plain(obs, labels), atol=1e-6)
    # the coordinates matter: the same weights without them give other values
    zeroed = build_network(shape(coordinate_features=6), seed=4,
                           coordinates=torch.zeros_like(table))
    assert not torch.allclose(with_coords(obs, labels), zeroed(obs, labels))
    with pytest.raises(ValueError, match="coordinate table"):
        build_network(shape(coordinate_features=6), seed=4)


def test_the_trainer_feeds_each_cells_coordinates_and_its_policy_keeps_them(tmp_path) -> None:
    from ethiplan.agent.checkpoint import load_policy
    from ethiplan.agent.network import coordinate_table
    from ethiplan.agent.train import Trainer

    spec = corridor()
    t = Trainer(spec, resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 2,
                                                    "obs_coordinates": 2, "learning_starts": 50}))
    want = coordinate_table(t.product.pomdp.cells, spec.grid.height, spec.grid.width, 2)
    for net in (t.net, t.target, t.average):
        assert torch.equal(net.cell_coordinates, want)
    for _ in range(40):
        t.step()
    torch.save(t.policy_state(), tmp_path / "policy.pt")
    net, loaded = load_policy(tmp_path / "policy.pt")
    assert loaded == t.shape and torch.equal(net.cell_coordinates, want)
    obs = torch.as_tensor(t.hist.obs, dtype=torch.long)
    labels = torch.as_tensor(t.hist.labels, dtype=torch.long)
    with torch.no_grad():
        assert torch.equal(net(obs, labels), t.net(obs, labels))
    off = Trainer(spec, resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 2}))
    assert off.shape.coordinate_features == 0 and not hasattr(off.net, "cell_coordinates")


# -- the moves as inputs (action_inputs) -----------------------------------


def test_histories_with_moves_fold_each_observations_action_in() -> None:
    h = Histories(2, p=3, k=2, num_cells=9, moves=True)
    h.reset(np.array([4, 5]))
    assert h.obs.tolist() == [[9, 9, 4], [9, 9, 5]]  # the first observation has no move before it
    h.obs, h.labels = h.advance(np.array([1, 2]), np.array([1, 0]), np.array([False, True]), np.array([3, 6]))
    # cell + 10 * (action + 1); the epsilon-action (copy 1) adds no observation
    assert h.obs.tolist() == [[9, 4, 1 + 10 * 4], [9, 9, 5]]
    from ethiplan.agent.history import observed_cells

    assert observed_cells(h.obs, 9).tolist() == [[9, 4, 1], [9, 9, 5]]
    assert h.observations(h.obs).tolist() == [[9, 4, 1], [9, 9, 5]]
    h.restart(np.array([0]), np.array([7, 0]))
    assert h.obs.tolist() == [[9, 9, 7], [9, 9, 5]]
    with pytest.raises(ValueError, match="actions"):
        h.advance(np.array([1, 2]), np.array([1, 0]), np.array([False, False]))
    # a vector observation gets its move's one-hot over num_actions + 1 slots appended; the padding stays 0
    v = Histories(2, p=2, k=1, num_cells=0, features=2, moves=True, num_actions=3)
    v.reset(np.array([[0.5, 1.0], [0.25, 1.0]]))
    assert v.obs.tolist() == [[[0] * 6, [0.5, 1, 1, 0, 0, 0]], [[0] * 6, [0.25, 1, 1, 0, 0, 0]]]
    v.obs, v.labels = v.advance(np.array([[0.75, 1.0], [0.0, 1.0]]), np.array([0, 0]), np.array([False, False]),
                                np.array([2, 0]))
    assert v.obs[:, -1].tolist() == [[0.75, 1, 0, 0, 0, 1], [0, 1, 0, 1, 0, 0]]
    assert v.observations(v.obs[:, -1]).tolist() == [[0.75, 1], [0, 1]]
    with pytest.raises(ValueError, match="number of actions"):
        Histories(2, p=3, k=2, num_cells=0, features=4, moves=True)


def test_a_move_adds_its_learnt_row_to_the_cells_embedding_row() -> None:
    """Q with moves is Q of the plain network whose embedding rows add the move's row (an exact rewrite)."""
    with_moves = build_network(shape(move_slots=6), seed=4)
    cells = torch.tensor([[10, 10, 2, 3, 4], [0, 9, 9, 1, 10]])
    labels = torch.tensor([[0, 0, 1], [0, 2, 6]])
    for slot in range(6):
        plain = build_network(shape(), seed=4)
        state = {k: v for k, v in with_moves.state_dict().items() if k != "obs_moves.weight"}
        with torch.no_grad():
            state["obs_gates.weight"] = state["obs_gates.weight"] + with_moves.obs_moves.weight[slot]
        plain.load_state_dict(state)
        assert torch.allclose(with_moves(cells + 11 * slot, labels), plain(cells, labels), atol=1e-6)
    # the moves matter: the same cells after other moves give other values
    assert not torch.allclose(with_moves(cells + 11, labels), with_moves(cells + 22, labels))


def test_the_trainer_folds_each_steps_action_into_its_window_and_its_policy_keeps_it(tmp_path) -> None:
    from ethiplan.agent.checkpoint import load_policy
    from ethiplan.agent.policy import NetworkPolicy
    from ethiplan.agent.sources import SourceError
    from ethiplan.agent.train import Trainer

    spec = corridor()
    t = Trainer(spec, resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 2,
                                                    "action_inputs": True, "learning_starts": 50}))
    C = t.product.num_cells
    assert t.shape.move_slots == t.product.num_actions + 1
    taken = []
    act = t.act
    t.act = lambda: taken.append(act()) or taken[-1]
    checked = 0
    for _ in range(60):
        before = t.hist.obs.copy()
        t.step()
        # the replay's newest step: its end window's newest entry is the cell reached after the action taken
        i = (t.replay.written - 1) % t.replay.T
        end, action = t.replay.next_obs[i], taken[-1]
        moved = action < t.product.num_physical
        assert (end[moved, -1] // (C + 1) == action[moved] + 1).all()
        assert (end[~moved] == before[~moved]).all()
        checked += moved.sum()
    assert checked > 100
    torch.save(t.policy_state(), tmp_path / "policy.pt")
    net, loaded = load_policy(tmp_path / "policy.pt")
    assert loaded == t.shape and NetworkPolicy(net, loaded).moves
    off = Trainer(spec, resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 2,
                                                      "action_inputs": False}))
    assert off.shape.move_slots == 0 and not off.hist.moves
