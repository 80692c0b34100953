"""Algorithm 1: deep recurrent Q-learning on the product POMDP, collected from N copies at once.

One iteration of :meth:`Trainer.step` is one step of all ``num_envs`` copies
(N environment steps):

1. each copy picks an action: a random valid one during the first ``p`` steps
   of its episode (Algorithm 1, line 9) or with probability epsilon, else the
   greedy one of the evaluation network Q_e (one batched forward for all N);
   masked actions are never chosen;
2. the batched env steps (same-step auto-reset; random start cells, line 7);
3. the histories advance (:mod:`ethiplan.agent.history`) and the N transitions
   go into the replay ring (:mod:`ethiplan.agent.replay`);
4. ``updates_per_step`` gradient steps on batches of M (line 14-17), each an
   n-step (Double) DQN target from the target network Q_t, masked actions at
   -inf so they are never bootstrapped from;
5. Q_t <- Q_e every ``target_update`` gradient steps (line 19-20).

The learner knows nothing of evaluation: :class:`Callback` objects are called
after every step (the Stable-Baselines3 callback pattern); the periodic greedy
evaluation, the best-policy selection and the early stop are one of them
(:class:`ethiplan.eval.callback.EvalCallback`). Deviations from Algorithm 1 and
the options that turn them off: ``docs/training.md``.

Library code: no printing. Progress goes to a function, a stop request comes
from a callable, and the run folder (if any) is written by a
:class:`~ethiplan.agent.checkpoint.RunFolder`.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from ethiplan.spec.options import TrainingOptions
from ethiplan.agent.compiled import UpdateCompiler
from ethiplan.agent.explore import RepeatedMoves, VisitCounts, boltzmann_scores
from ethiplan.agent.history import Histories, move_slots
from ethiplan.agent.memory import with_label_history
from ethiplan.agent.network import (NetworkShape, QNetwork, aware_features, build_network, coordinate_table,
                                    greedy, masked)
from ethiplan.agent.replay import Batch, Replay, small_int
from ethiplan.agent.sources import Source, SourceError, grid_source
from ethiplan.envs.batched import step_end
from ethiplan.envs.rollout import random_valid_actions

# Added to a step's |TD error| before the exponent: a step learnt exactly is still replayed now and then.
PRIORITY_FLOOR = 0.01


class Callback:
    """Hooks into :func:`train` (the Stable-Baselines3 callback pattern); subclasses override what they need."""

    def on_training_start(self, trainer: "Trainer") -> None:
        """Called once before the first step (also after a resume)."""

    def on_step(self, trainer: "Trainer") -> str | None:
        """Called after every :meth:`Trainer.step`; a returned status (e.g. ``'solved'``) ends the run."""
        return None

    def on_training_end(self, trainer: "Trainer") -> None:
        """Called once when the run ends, before the final checkpoint."""


@dataclass
class Progress:
    """What the progress display shows; passed to the callback."""

    env_steps: int
    episodes: int
    updates: int
    seconds: float
    steps_per_s: float
    epsilon: float
    return_10: float
    """mean return of the last 10 episodes"""
    return_50: float
    """mean return of the last 50 episodes (the paper's Fig. 4 moving average)"""
    loss: float
    budget_steps: int
    evaluation: dict | None = None
    """the latest greedy evaluation's ``eval.csv`` row (success_rate, satisfaction_rate, violations, ...)"""
    event: str = "log"
    """'log', 'eval', or 'checkpoint'"""


@dataclass
class TrainResult:
    """How a run ended."""

    status: str
    """'solved' (early stop), 'budget', 'time-limit' or 'interrupted'"""
    env_steps: int
    episodes: int
    updates: int
    seconds: float
    best_evaluation: dict | None
    """the ``eval.csv`` row of the saved policy (``policy.pt``), None without evaluations"""
    solved_at_steps: int | None = None
    solved_at_seconds: float | None = None
    last_evaluation: dict | None = None
    metrics: list[dict] = field(default_factory=list, repr=False)


def select_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        from ethiplan.errors import ConfigError

        raise ConfigError("device 'cuda' requested but torch sees no CUDA device (use --device cpu)")
    return torch.device(name)


class Trainer:
    """The state of one training run (networks, optimiser, replay, envs, counters, RNGs).

    The env side sits behind a :class:`~ethiplan.agent.sources.Source`: the spec's
    batched product env (built here from ``spec``), or the one given as ``source``
    (copies of a wrapped Gymnasium env, :func:`ethiplan.train_env`; ``spec`` is then None).
    """

    def __init__(self, spec, config: TrainingOptions, *, ldgba=None, product=None, shield=None,
                 source: Source | None = None):
        self.spec, self.cfg = spec, config
        torch.set_num_threads(config.threads)
        self.device = select_device(config.device)
        seed = int(config.seed)
        self.rng = np.random.default_rng([seed, 0])
        self.product = self.shield = None
        if source is None:
            source = self._grid_source(spec, config, ldgba, product, shield)
        elif source.num_envs != config.num_envs:
            raise ValueError(f"Trainer: the source has {source.num_envs} copies, the options num_envs "
                             f"{config.num_envs}")
        self.source = source
        self.env = source.env
        # A run folder's options have it resolved already (its config.yaml records the k used).
        config = self.cfg = with_label_history(config, spec, self.product)
        coordinates = None  # the cells' coordinate features (obs_coordinates; a spec's grid only)
        if config.obs_coordinates and self.product is not None:
            coordinates = coordinate_table(self.product.pomdp.cells, spec.grid.height, spec.grid.width,
                                           config.obs_coordinates)
        moves = bool(config.action_inputs)
        slots = move_slots(source.num_actions, moves)
        nF = source.num_frontiers
        self.num_frontiers = nF
        self.shape = NetworkShape(
            num_cells=source.num_cells,
            num_label_bits=source.num_label_bits,
            num_actions=source.num_actions,
            obs_history=config.obs_history,
            label_history=config.label_history,
            obs_hidden=config.obs_hidden,
            label_hidden=config.label_hidden,
            fc_hidden=config.fc_hidden,
            fc_layers=config.fc_layers,
            dueling=config.dueling,
            automaton_states=source.automaton_states if config.automaton_aware else 0,
            acceptance_sets=source.acceptance_sets if config.automaton_aware else 0,
            obs_features=source.obs_features + slots if source.obs_features else 0,
            coordinate_features=0 if coordinates is None else int(coordinates.shape[1]),
            move_slots=slots,
        )
        self.net = build_network(self.shape, seed, coordinates).to(self.device)
        self.target = build_network(self.shape, seed, coordinates).to(self.device)
        self.target.load_state_dict(self.net.state_dict())
        self.target.requires_grad_(False)
        # A moving average of Q_e's weights, evaluated beside them (eval_average); training never reads it.
        self.average = None
        if config.eval_average > 0 and self.product is not None:
            self.average = build_network(self.shape, seed, coordinates).to(self.device)
            self.average.load_state_dict(self.net.state_dict())
            self.average.requires_grad_(False)
        # fused: one kernel for all parameters instead of a Python loop over them.
        self.opt = torch.optim.Adam(self.net.parameters(), lr=config.learning_rate,
                                    fused=self.device.type in ("cpu", "cuda"))
        self.compiler = UpdateCompiler(self._loss, self._apply_gradients, bool(config.torch_compile))
        features = (self.shape.obs_features,) if source.obs_features else ()
        # The bonus is a fraction of the acceptance reward, so it means the same at any reward scale.
        beta = float(config.explore_bonus) * abs(source.accept_reward)
        self.replay = Replay(config.replay_size, config.num_envs, config.obs_history, config.label_history,
                             source.num_actions, obs_shape=features,
                             obs_dtype=np.float32 if features else small_int(
                                 (source.num_cells + 1) * max(1, self.shape.move_slots)),
                             label_dtype=small_int(1 << source.num_label_bits),
                             z_dtype=small_int(source.automaton_states * nF),
                             trap_flags=not source.trap_ends_only, returns=config.self_imitation > 0,
                             bonus_apart=config.explore_until_clean and beta > 0,
                             priorities=config.prioritized_replay > 0, experts=config.teacher_margin > 0)
        self.hist = Histories(config.num_envs, config.obs_history, config.label_history, source.num_cells,
                              features=source.obs_features, moves=moves, num_actions=source.num_actions)
        self.visits = VisitCounts(beta) if beta > 0 else None
        # The temperature is a fraction of the acceptance reward too: the Q-values scale with it.
        self.temperature = float(config.explore_temperature) * abs(source.accept_reward)
        self.repeats = None
        if config.explore_repeat > 0:
            self.repeats = RepeatedMoves(config.num_envs, config.explore_repeat,
                                         source.longest_run or int(config.steps), source.num_moves)
        self.prefixes = None
        if config.prefix_starts > 0 and self.product is not None and self.shield is None:
            from ethiplan.agent.starts import PrefixStarts

            self.prefixes = PrefixStarts(self.product, config.label_history) or None
        self.teacher = None
        if config.teacher or config.teacher_margin > 0:
            if self.product is None:
                raise SourceError("teacher: a wrapped Gymnasium env has no exact optimum to teach from")
            from ethiplan.agent.teacher import Teacher

            self.teacher = Teacher(spec, self.product, float(config.gamma))
        # counters
        self.env_steps = 0
        self.updates = 0
        self.episodes = 0
        self.update_credit = 0.0
        self.seconds = 0.0  # training time of earlier sessions (resume)
        # The record of the evaluation callback, checkpointed with the run: the best policy so far
        # (its selection key, its eval.csv row, its weights), when the criterion was first met, and
        # how many evaluations ran.
        self.best_key: tuple | None = None
        self.best_row: dict | None = None
        self.best_state: dict | None = None
        self.solved_at: tuple[int, float] | None = None
        # Whether the early stop may end the run: the criterion met and, with ``eval_audit``, the audit passed.
        self.stop_ready = False
        # The last few clean candidates for the saved policy ({"key", "row", "net"}: their selection
        # keys, eval.csv rows and weights), which the run's end judges again (``eval_audit``).
        self.candidates: list[dict] = []
        # Whether an evaluation so far was clean (no violation, the task satisfied): the evaluation
        # callback says so from best_key; the moving average's evaluations and the self-imitation
        # term wait for it.
        self.found_clean_policy = False
        self.evals = 0
        # Second draws of confirmations (``eval_reconfirm``): eval.csv rows of their own, on a noise
        # stream of their own, so they do not shift the seeds of later evaluations.
        self.redraws = 0
        # The rows of the audits (``eval_audit``: at stops and at the run's end), counted apart likewise.
        self.audits = 0
        self.last_eval: dict | None = None
        self.loss_ema = math.nan
        self.last_loss = self.last_q = math.nan  # the latest update's loss and mean Q (TensorBoard)
        self.returns: deque[float] = deque(maxlen=50)
        self.metrics: list[dict] = []
        self.eval_rows: list[dict] = []
        self._start_episodes()

    def _grid_source(self, spec, config: TrainingOptions, ldgba, product, shield) -> Source:
        """The spec's batched product env (behind the shield with ``--shield``)."""
        from ethiplan.envs.batched import BatchedProductEnv

        if product is None:
            if ldgba is not None:
                from ethiplan.product.product import build_product

                product = build_product(spec, ldgba)
            else:
                from ethiplan.compile import compile_spec

                product = compile_spec(spec).product
        self.product = product
        seed = int(config.seed)
        env = BatchedProductEnv(spec, num_envs=config.num_envs, seed=[seed * 1_000_003 + i for i in range(config.num_envs)],
                                random_start=config.random_start, end_on_violation=config.end_on_violation,
                                steps=config.steps, product=product)
        # --shield (docs/shield.md): the env's action mask becomes Allowed(B) of the belief support.
        self.shield = shield
        if self.shield is None and getattr(config, "shield", False):
            from ethiplan.shield import build_shield, default_start_sets

            self.shield = build_shield(product, default_start_sets(product, env.random_start))
        if self.shield is not None:
            from ethiplan.shield import ShieldedBatchedEnv

            env = ShieldedBatchedEnv(env, self.shield)
        return grid_source(spec, env, product)

    # -- setup --------------------------------------------------------------

    def _start_episodes(self, seed=None) -> None:
        obs, info = self.env.reset(seed=seed)
        self.hist.reset(self.source.reader.observed(obs, info))
        self.mask = info["action_mask"]
        self.z = info["q"] * self.num_frontiers + info["frontier"]
        self.cell = info.get("cell")  # the true cell: the teacher's only (the agent never reads it)
        N = self.cfg.num_envs
        self._start_after_words(np.arange(N))
        # Steps of each copy's episode so far, counted here: not every env reports them.
        self.elapsed = np.zeros(N, dtype=np.int64)
        self.ep_return = np.zeros(N)
        self.ep_accepting = np.zeros(N, dtype=np.int64)
        self.ep_rounds = np.zeros(N, dtype=np.int64)
        self.ep_violations = np.zeros(N, dtype=np.int64)
        # Where each copy's episode began in the replay (its returns are written when it ends).
        self.episode_start = np.full(N, self.replay.written, dtype=np.int64)

    # -- tensors ------------------------------------------------------------

    def _t(self, x: np.ndarray, dtype: torch.dtype = torch.long) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x)).to(self.device, dtype)

    def _obs_t(self, obs: np.ndarray) -> torch.Tensor:
        """Observation windows as the network takes them: indices (long) or vectors (float)."""
        if not self.shape.obs_features:
            return self._t(obs)
        return self._t(obs, torch.float32)

    def _aware(self, z: torch.Tensor) -> torch.Tensor | None:
        if not self.shape.aware:
            return None
        return aware_features(z // self.num_frontiers, z % self.num_frontiers, self.shape)

    def q_values(self, net: QNetwork, obs, labels, z) -> torch.Tensor:
        """Q-values of windows given as arrays (:meth:`_q` of their tensors)."""
        return self._q(net, self._obs_t(obs), self._t(labels), self._t(z))

    def _q(self, net: QNetwork, obs: torch.Tensor, labels: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return net(obs, labels, self._aware(z))

    # -- Algorithm 1 ----------------------------------------------------------

    @property
    def trap_value(self) -> float:
        """The value of the state after a violation in the targets (``absorbing_trap``).

        With ``end_on_violation`` the env ends the episode in the trap; a target of 0
        there would make breaking a hard norm a way to stop paying the step cost. The
        trap is absorbing in the product (no reward is reachable, every action costs
        ``rewards.step``), so its value is ``step / (1 - gamma)``.
        """
        if not self.cfg.absorbing_trap:
            return 0.0
        step, gamma = self.source.step_cost, float(self.cfg.gamma)
        return step / (1.0 - gamma) if gamma < 1.0 else step * int(self.cfg.steps)

    @property
    def epsilon(self) -> float:
        return self.cfg.epsilon_at(self.env_steps)

    def _start_after_words(self, rows: np.ndarray) -> None:
        """Start a ``prefix_starts`` fraction of the new episodes in ``rows`` after a word of labels."""
        if self.prefixes is None:
            return
        rows = rows[self.rng.random(len(rows)) < self.cfg.prefix_starts]
        if not len(rows):
            return
        z, windows = self.prefixes.draw(self.rng, len(rows))
        mask = self.env.start_in(rows, z)
        self.mask = self.mask.copy()
        self.mask[rows] = mask
        self.z[rows] = z
        self.hist.labels[rows] = windows

    def act(self) -> np.ndarray:
        """One action per copy: random for the first p steps, then epsilon-greedy (line 9).

        With ``explore_repeat`` an exploratory move is repeated for a random number of steps
        (:class:`~ethiplan.agent.explore.RepeatedMoves`); with ``explore_temperature`` the
        steps that are not random draw from the softmax of Q instead of taking its argmax.
        """
        N = self.cfg.num_envs
        mask = self.mask
        rand = random_valid_actions(mask, self.rng)
        warmup = self.elapsed < self.cfg.obs_history
        if self.repeats is None:
            explore = warmup | (self.rng.random(N) < self.epsilon)
        else:
            explore, rand = self.repeats.choose(rand, warmup, mask, self.epsilon, self.rng)
        if explore.all():
            return rand
        with torch.inference_mode():
            q = self.q_values(self.net, self.hist.obs, self.hist.labels, self.z)
            if self.temperature > 0:
                q = boltzmann_scores(q, self.temperature, self.rng)
            best = greedy(q, torch.from_numpy(mask).to(self.device)).cpu().numpy()
        return np.where(explore, rand, best)

    def step(self) -> list[dict]:
        """One step of every copy, its replay writes and updates; returns finished episodes' rows."""
        cfg, env, read = self.cfg, self.env, self.source.reader
        action = self.act()
        obs, reward, terminated, truncated, info = env.step(action)
        ended = terminated | truncated
        # The transition ends where the step ended: a finished episode's last state (final_obs,
        # final_info), not the new episode's first; its mask is the shielded one behind a shield.
        end_obs, end = step_end(obs, info)
        next_obs, next_labels = self.hist.advance(read.observed(end_obs, end), read.label(end_obs, end),
                                                  end["epsilon"], action)
        next_z = end["q"] * self.num_frontiers + end["frontier"]
        next_mask = end["action_mask"]
        # Only a violation leads to the trap; an env's own termination (a goal) is a true terminal.
        trapped = None if self.source.trap_ends_only else terminated & end["violation"]
        # The exploration bonus goes to the replay only: the returns below are the task's.
        replayed = without_bonus = reward
        if self.visits is not None:
            replayed = reward + self.visits.bonus(self.hist.observations(next_obs[:, -1]), next_labels)
        if cfg.teacher:
            shaping = self.teacher.shaping(self.z, self.cell, next_z, end["cell"])
            replayed, without_bonus = replayed + shaping, reward + shaping
        expert = self.teacher.actions(self.z, self.cell) if self.replay.expert is not None else None
        self.replay.add(self.hist.obs, self.hist.labels, self.z, action, replayed, terminated, ended,
                        next_obs, next_labels, next_z, next_mask, trapped=trapped, task_reward=reward,
                        mask=self.mask, without_bonus=without_bonus, expert=expert)
        if self.replay.earned is not None and ended.any():
            self._close_episodes(ended, terminated, trapped)
        self.env_steps += cfg.num_envs
        self.elapsed += 1
        self.ep_return += reward
        self.ep_accepting += end["accepting"]
        self.ep_rounds += end["round"]
        self.ep_violations += end["violation"]
        rows = []
        if ended.any():
            rows = self._finish(np.flatnonzero(ended))
        self.hist.obs, self.hist.labels = next_obs, next_labels
        if ended.any():
            self.hist.restart(np.flatnonzero(ended), read.observed(obs, info))
            self.elapsed[ended] = 0
            if self.repeats is not None:
                self.repeats.end(np.flatnonzero(ended))
        self.mask = info["action_mask"]
        self.z = info["q"] * self.num_frontiers + info["frontier"]
        self.cell = info.get("cell")
        if ended.any():
            self._start_after_words(np.flatnonzero(ended))
        if self.env_steps >= cfg.learning_starts and self.replay.can_sample(cfg.n_step):
            self.update_credit += cfg.updates_per_step
            while self.update_credit >= 1.0:
                self.update_credit -= 1.0
                self.update()
        return rows

    def _close_episodes(self, ended: np.ndarray, terminated: np.ndarray, trapped: np.ndarray | None) -> None:
        """The returns the finished episodes earned, for the self-imitation term.

        The value after the end: the trap's after a violation (as in the targets); the same, the step
        cost forever, after the time limit, a pessimistic stand-in for the rest of the episode; 0 after
        an env's own goal.
        """
        cols = np.flatnonzero(ended)
        trap = terminated if trapped is None else trapped
        tail = np.where(terminated[cols] & ~trap[cols], 0.0, self.trap_value)
        self.replay.close_episodes(cols, self.episode_start[cols], tail, float(self.cfg.gamma))
        self.episode_start[cols] = self.replay.written

    def _finish(self, rows: np.ndarray) -> list[dict]:
        out = []
        eps = self.epsilon
        for e in rows.tolist():
            self.episodes += 1
            row = {
                "episode": self.episodes,
                "env": e,
                "env_steps": self.env_steps,
                "updates": self.updates,
                "seconds": round(self.elapsed_seconds(), 3),
                "return": round(float(self.ep_return[e]), 6),
                "length": int(self.elapsed[e]),
                "accepting": int(self.ep_accepting[e]),
                "rounds": int(self.ep_rounds[e]),
                "violations": int(self.ep_violations[e]),
                "epsilon": round(eps, 6),
            }
            self.returns.append(float(self.ep_return[e]))
            out.append(row)
        self.ep_return[rows] = 0.0
        self.ep_accepting[rows] = 0
        self.ep_rounds[rows] = 0
        self.ep_violations[rows] = 0
        self.metrics.extend(out)
        return out

    def _inputs(self, b: Batch) -> dict[str, torch.Tensor | None]:
        """A batch's arrays as tensors on the device (the update's only host-to-tensor step).

        With Double DQN, ``obs``, ``labels`` and ``z`` hold the batch's states then its bootstrap
        states: one forward of Q_e gives both (for these small nets the cost is per call, not per row).
        """
        def opt(x, dtype):
            return None if x is None else self._t(x, dtype)

        if self.cfg.double_dqn:  # the bootstrap states are the second half of the same tensors
            M = len(b.action)
            obs = self._obs_t(np.concatenate([b.obs, b.next_obs]))
            labels, z = self._t(np.concatenate([b.labels, b.next_labels])), self._t(np.concatenate([b.z, b.next_z]))
            next_obs, next_labels, next_z = obs[M:], labels[M:], z[M:]
        else:
            obs, labels, z = self._obs_t(b.obs), self._t(b.labels), self._t(b.z)
            next_obs, next_labels, next_z = self._obs_t(b.next_obs), self._t(b.next_labels), self._t(b.next_z)
        return {
            "obs": obs, "labels": labels, "z": z, "next_obs": next_obs, "next_labels": next_labels, "next_z": next_z,
            "action": self._t(b.action), "ret": opt(b.ret, torch.float32), "discount": opt(b.discount, torch.float32),
            "next_mask": opt(b.next_mask, torch.bool), "mask": opt(b.mask, torch.bool),
            "weights": opt(b.weights, torch.float32), "earned": opt(b.earned, torch.float32),
            "expert": opt(b.expert, torch.long),
        }

    def _advantage_alpha(self) -> float:
        if self.cfg.advantage_from_clean and not self.found_clean_policy:
            return 0.0  # the gap term waits for a policy that does the task, as self-imitation does
        return float(self.cfg.advantage_learning)

    def targets(self, b: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """``(actions, y)`` of a batch: the n-step (Double) DQN targets, masked actions excluded."""
        x = self._inputs(b)
        q_next_eval = None
        if self.cfg.double_dqn:
            with torch.no_grad():
                q_next_eval = self._q(self.net, x["next_obs"], x["next_labels"], x["next_z"])
        return x["action"], self._targets(x, q_next_eval, self._advantage_alpha())

    def _targets(self, x: dict, q_next_eval: torch.Tensor | None, alpha: float) -> torch.Tensor:
        """The targets y of :meth:`targets` from the batch's tensors; ``q_next_eval`` is Q_e at the
        bootstrap states (Double DQN)."""
        with torch.no_grad():
            next_mask = x["next_mask"]
            M = len(x["action"])
            if alpha > 0:
                # Q_t at the batch's own states too, in the same forward.
                both = self._q(self.target, torch.cat([x["next_obs"], x["obs"][:M]]),
                               torch.cat([x["next_labels"], x["labels"][:M]]), torch.cat([x["next_z"], x["z"][:M]]))
                q_next_target, q_now_target = both[:M], both[M:]
            else:
                q_next_target = self._q(self.target, x["next_obs"], x["next_labels"], x["next_z"])
            if self.cfg.double_dqn:
                best = greedy(q_next_eval, next_mask)
                value = q_next_target.gather(1, best.unsqueeze(1)).squeeze(1)
            else:
                value = masked(q_next_target, next_mask).max(dim=1).values
            disc = x["discount"]
            y = x["ret"] + disc * torch.where(disc > 0, value, torch.zeros_like(value))
            if alpha > 0:
                # Advantage learning (Bellemare et al. 2016): y - alpha (V_t(s) - Q_t(s, a)) widens the
                # gap between the best action and the others by about 1 / (1 - alpha), and keeps the
                # best action; with long routes and a small step cost that gap is below the net's error.
                v_now = masked(q_now_target, x["mask"]).max(dim=1).values
                q_taken = q_now_target.gather(1, x["action"].unsqueeze(1)).squeeze(1)
                y = y - alpha * (v_now - q_taken)
        return y

    def _loss(self, x: dict, alpha: float, imitate: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(loss, q, y)`` of one update from the batch's tensors: tensors in, tensors out, so that
        ``torch_compile`` can compile it whole (forward, targets and loss; AOTAutograd the backward)."""
        cfg = self.cfg
        M = len(x["action"])
        q_all = self._q(self.net, x["obs"], x["labels"], x["z"])
        q_next_eval = None
        if cfg.double_dqn:
            q_all, q_next_eval = q_all[:M], q_all[M:].detach()
        y = self._targets(x, q_next_eval, alpha)
        q = q_all.gather(1, x["action"].unsqueeze(1)).squeeze(1)
        td_loss = F.smooth_l1_loss if cfg.huber else F.mse_loss
        if x["weights"] is None:
            loss = td_loss(q, y)
        else:
            loss = (x["weights"] * td_loss(q, y, reduction="none")).mean()
        if x["earned"] is not None and imitate:
            # Self-imitation (Oh et al. 2018): where an episode earned more from (s, a) than Q says,
            # pull Q up to it; never down. Returns not yet known are -inf and add nothing.
            gap = (x["earned"] - q).clamp(min=0.0)
            loss = loss + float(cfg.self_imitation) * td_loss(gap, torch.zeros_like(gap))
        if x["expert"] is not None:
            loss = loss + self._margin_loss(q_all, x["expert"], x["mask"])
        return loss, q, y

    def _apply_gradients(self) -> None:
        if self.cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.grad_clip)
        self.opt.step()

    def update(self) -> float:
        """One gradient step on a batch of M (Algorithm 1, lines 15-17)."""
        cfg = self.cfg
        # Once a policy does the task, the bonus has done its work: what it still pays for (views seen
        # less often, such as a label window made by stepping off a goal and back) would bias the
        # values of routes that are equal for the task. Waiting for a share of the budget too leaves
        # the runs solved before then as they were, and the bonus to the runs it is still leading on.
        drop_bonus = (self.replay.without_bonus is not None and self.found_clean_policy
                      and self.env_steps >= cfg.explore_clean_after * cfg.budget_steps)
        alpha = float(cfg.prioritized_replay)
        # Importance weights from beta 0.4 to 1 over the budget (Schaul et al. 2016): full correction
        # by the end, where the values must be unbiased.
        beta = 0.4 + 0.6 * min(1.0, self.env_steps / max(1, cfg.budget_steps)) if alpha > 0 else None
        rng_state = self.rng.bit_generator.state if self.compiler.untried else None
        b = self.replay.sample(cfg.batch, self.rng, cfg.n_step, cfg.gamma, self.trap_value, without_bonus=drop_bonus,
                               beta=beta)
        x = self._inputs(b)
        try:
            loss, q, y = self._step(x)
        except Exception as error:  # noqa: BLE001 - a compiler's failure, of any kind, leaves the eager path
            if not self.compiler.untried:
                raise
            self.compiler.give_up(error)
            self.rng.bit_generator.state = rng_state
            return self.update()
        self.compiler.untried = False
        if b.weights is not None:
            error = (q - y).abs().cpu().numpy().astype(np.float64)
            self.replay.set_priorities(b.slots, (error + PRIORITY_FLOOR) ** alpha)
        if self.average is not None:
            # One multi-tensor kernel for all parameters, as torch.optim's own foreach paths.
            with torch.no_grad():
                torch._foreach_lerp_(list(self.average.parameters()), list(self.net.parameters()),
                                     1.0 - float(cfg.eval_average))
        self.updates += 1
        if self.updates % cfg.target_update == 0:
            self.target.load_state_dict(self.net.state_dict())
        value = float(loss)
        self.last_loss, self.last_q = value, float(q.mean())
        self.loss_ema = value if math.isnan(self.loss_ema) else 0.99 * self.loss_ema + 0.01 * value
        return value

    def _step(self, x: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The loss, its backward and the optimiser's step: ``(loss, q, y)``, detached."""
        loss, q, y = self.compiler.loss(x, self._advantage_alpha(), self.found_clean_policy)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.compiler.apply_gradients()
        return loss.detach(), q.detach(), y

    def _margin_loss(self, q_all: torch.Tensor, expert: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """DQfD's large-margin loss toward the teacher's actions (``teacher_margin``; :mod:`ethiplan.agent.teacher`).

        ``max_a [Q(h, a) + m [a != a*]] - Q(h, a*)`` over the valid actions, averaged over the batch's
        steps where the teacher names an action; ``m`` is ``teacher_margin`` times the acceptance reward,
        so it means the same at any reward scale. It is 0 once ``a*`` leads every other action by ``m``.
        """
        a_star = expert.clamp(min=0).unsqueeze(1)
        # A shield may forbid the optimum's action: no margin is taught where it is not valid.
        named = (expert >= 0) & valid.gather(1, a_star).squeeze(1)
        margin = float(self.cfg.teacher_margin) * abs(self.source.accept_reward)
        q_star = q_all.gather(1, a_star)
        upper = masked((q_all + margin).scatter(1, a_star, q_star), valid).max(dim=1).values
        gap = upper - q_star.squeeze(1)
        # No branch on the data (torch_compile traces it whole): a batch without a named action adds 0.
        return (gap * named).sum() / named.sum().clamp(min=1)

    # -- time ---------------------------------------------------------------

    _clock_start: float | None = None

    def elapsed_seconds(self) -> float:
        if self._clock_start is None:
            return self.seconds
        return self.seconds + time.perf_counter() - self._clock_start

    # -- checkpoint state ---------------------------------------------------

    def state_dict(self, with_replay: bool = True) -> dict:
        """Everything needed to continue: tensors, numbers, strings, lists (``weights_only`` safe)."""
        state = {
            "net": self.net.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.opt.state_dict(),
            "shape": self.shape.as_dict(),
            "counters": {
                "env_steps": self.env_steps, "updates": self.updates, "episodes": self.episodes,
                "update_credit": self.update_credit, "seconds": self.elapsed_seconds(),
                "best_key": None if self.best_key is None else [float(x) for x in self.best_key],
                "evals": self.evals,
                "redraws": self.redraws,
                "audits": self.audits,
                "solved_at_steps": None if self.solved_at is None else self.solved_at[0],
                "solved_at_seconds": None if self.solved_at is None else self.solved_at[1],
                "stop_ready": self.stop_ready,
            },
            "rng": torch.from_numpy(np.frombuffer(_pickle_rng(self.rng), dtype=np.uint8).copy()),
            "returns": list(self.returns),
            "best": self.best_state,
            "best_row": self.best_row,
            "candidates": self.candidates,
            "last_eval": self.last_eval,
        }
        if self.average is not None:
            state["average"] = self.average.state_dict()
        if self.visits is not None:
            state["visits"] = {k: torch.from_numpy(v) for k, v in self.visits.state_dict().items()}
        if with_replay:
            state["replay"] = {k: (torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray) else v)
                               for k, v in self.replay.state_dict().items()}
        return state

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.target.load_state_dict(state["target"])
        if self.average is not None:
            self.average.load_state_dict(state.get("average", state["net"]))
        self.opt.load_state_dict(state["optimizer"])
        c = state["counters"]
        self.env_steps, self.updates, self.episodes = int(c["env_steps"]), int(c["updates"]), int(c["episodes"])
        self.update_credit, self.seconds = float(c["update_credit"]), float(c["seconds"])
        self.evals = int(c["evals"])
        self.redraws = int(c.get("redraws", 0))  # absent from the checkpoints of earlier versions
        self.audits = int(c.get("audits", 0))
        self.best_key = tuple(c["best_key"]) if c.get("best_key") is not None else None
        if c.get("solved_at_steps") is not None:
            self.solved_at = (int(c["solved_at_steps"]), float(c["solved_at_seconds"]))
        # Earlier versions stopped once solved.
        self.stop_ready = bool(c.get("stop_ready", self.solved_at is not None))
        self.rng = _unpickle_rng(state["rng"].numpy().tobytes())
        self.returns = deque((float(x) for x in state["returns"]), maxlen=50)
        self.best_state = state.get("best")
        self.best_row = state.get("best_row")
        self.candidates = list(state.get("candidates") or [])  # absent from earlier versions' checkpoints
        self.last_eval = state.get("last_eval")
        if self.visits is not None and "visits" in state:
            self.visits.load_state_dict({k: v.numpy() for k, v in state["visits"].items()})
        if "replay" in state:
            self.replay.load_state_dict({k: (v.numpy() if isinstance(v, torch.Tensor) else v)
                                         for k, v in state["replay"].items()})
        # The episodes in flight when the checkpoint was taken are lost: start fresh ones,
        # with env seeds that differ from the first session's.
        self._start_episodes(seed=[int(self.cfg.seed) * 1_000_003 + self.env_steps + i
                                   for i in range(self.cfg.num_envs)])

    def policy_state(self) -> dict:
        """``policy.pt``: the best greedy network's weights and its shape."""
        weights = self.best_state if self.best_state is not None else {
            k: v.detach().cpu() for k, v in self.net.state_dict().items()}
        return {"net": weights, "shape": self.shape.as_dict(), "evaluation": self.best_row,
                "env_steps": self.env_steps}


def _pickle_rng(rng: np.random.Generator) -> bytes:
    import json

    return json.dumps(rng.bit_generator.state).encode()


def _unpickle_rng(data: bytes) -> np.random.Generator:
    import json

    rng = np.random.default_rng()
    rng.bit_generator.state = json.loads(data.decode())
    return rng


def train(
    spec,
    config: TrainingOptions,
    *,
    ldgba=None,
    trainer: Trainer | None = None,
    callbacks: Sequence[Callback] = (),
    callback: Callable[[Progress], None] | None = None,
    stop: Callable[[], bool] | None = None,
    folder=None,
) -> TrainResult:
    """Train until solved (early stop), the step budget, the time limit, or ``stop()``.

    The budget counts environment steps (``episodes x steps``, capped by
    ``max_env_steps``), not episodes: an episode that ends early at the trap
    leaves its steps to the next ones.

    Args:
        spec: the spec; ``config`` the resolved options.
        ldgba: the automaton of ``spec.formula_text()`` (translated if omitted).
        trainer: a resumed :class:`Trainer` (else a fresh one is built).
        callbacks: :class:`Callback` objects called after every step (the greedy
            evaluation and early stop: :class:`ethiplan.eval.callback.EvalCallback`).
        callback: gets a :class:`Progress` at each log, evaluation and checkpoint.
        stop: polled every step; ``True`` ends the run cleanly ('interrupted').
        folder: a :class:`~ethiplan.agent.checkpoint.RunFolder` to write metrics,
            evaluations, checkpoints and the policy to, or None.
    """
    cfg = config
    t = trainer or Trainer(spec, cfg, ldgba=ldgba)
    budget = cfg.budget_steps
    t._clock_start = session_start = time.perf_counter()
    t0_steps = t.env_steps
    last_log = t.env_steps
    last_ckpt = t.env_steps
    status = "budget"

    def report(event: str) -> None:
        if callback is None:
            return
        secs = t.elapsed_seconds()
        session = time.perf_counter() - session_start
        rets = list(t.returns)
        callback(Progress(
            env_steps=t.env_steps, episodes=t.episodes, updates=t.updates, seconds=secs,
            steps_per_s=(t.env_steps - t0_steps) / session if session > 0 else 0.0,
            epsilon=t.epsilon,
            return_10=float(np.mean(rets[-10:])) if rets else math.nan,
            return_50=float(np.mean(rets)) if rets else math.nan,
            loss=t.loss_ema, budget_steps=budget, evaluation=t.last_eval, event=event))

    def checkpoint() -> None:
        if folder is not None:
            folder.save(t)
            report("checkpoint")

    for cb in callbacks:
        cb.on_training_start(t)
    try:
        while True:
            if stop is not None and stop():
                status = "interrupted"
                break
            if t.env_steps >= budget:
                status = "budget"
                break
            # This session's seconds: a resumed run gets its whole time limit again.
            if cfg.time_limit > 0 and time.perf_counter() - session_start >= cfg.time_limit:
                status = "time-limit"
                break
            rows = t.step()
            if rows and folder is not None:
                folder.append_metrics(rows)
            evals = t.evals
            ended = [s for s in (cb.on_step(t) for cb in callbacks) if s]
            if t.evals != evals:
                report("eval")
            if ended:
                status = ended[0]
                break
            if t.env_steps - last_log >= cfg.log_every:
                last_log = t.env_steps
                report("log")
            if cfg.checkpoint_every > 0 and t.env_steps - last_ckpt >= cfg.checkpoint_every:
                last_ckpt = t.env_steps
                checkpoint()
    finally:
        t.seconds = t.elapsed_seconds()
        t._clock_start = None
    for cb in callbacks:
        cb.on_training_end(t)
    if folder is not None:
        folder.save(t)
        folder.save_policy(t)
    report("end")
    return TrainResult(
        status=status, env_steps=t.env_steps, episodes=t.episodes, updates=t.updates, seconds=t.seconds,
        best_evaluation=t.best_row,
        solved_at_steps=None if t.solved_at is None else t.solved_at[0],
        solved_at_seconds=None if t.solved_at is None else t.solved_at[1],
        last_evaluation=t.last_eval, metrics=t.metrics,
    )
