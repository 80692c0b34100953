"""The replay memory D: a preallocated ring of small integer arrays, sampled in batches.

Transitions are written one step of all N copies at a time, so the ring is
laid out ``(T, N)``: slot ``t % T`` of column ``e`` is copy ``e``'s ``t``-th
step. The windows (last p observations, last k labels) are stored as int16
arrays of the step's start and end (float32 vectors for an env with vector observations,
:mod:`ethiplan.agent.sources`); an n-step sample reads ``n`` consecutive
slots of one column by integer indexing and folds them into

    G = sum_{j<m} gamma^j r_j,   bootstrap from the end state of step m-1 with gamma^m,

where ``m <= n`` stops at the first episode end: a *terminated* step bootstraps
with a constant (the trap's value after a violation, else 0), a *truncated*
one (the time limit) from its stored final window. On the grid every
termination is the trap; a wrapped env also terminates where the run ends
satisfied (a goal), so there the trap steps are stored apart (``trap_flags``). Everything is vectorised over the batch.

Each step also keeps the valid actions at its start (``Batch.mask``): an
advantage-learning target needs the best valid action of the sampled state.

With ``returns`` the ring also keeps each step's task reward and, once its
episode has ended (:meth:`Replay.close_episodes`), the discounted return the
episode earned from that step on: the lower bound of a self-imitation term
(``Batch.earned``; minus infinity while the episode runs). With ``bonus_apart`` it
keeps each step's replayed reward less its exploration bonus, and a sample may sum
those instead (``without_bonus``).

With ``priorities`` the ring keeps a sampling priority per step (proportional
prioritized replay, Schaul et al. 2016): a sample draws step i with probability
``P(i) = p_i / sum_j p_j``, exactly, in two stages: a ring row by its sum over
the copies (a cumulative sum over the T rows, not the T x N steps), then a copy
within the row. A new step gets the largest priority
given so far, and :meth:`Replay.set_priorities` replaces the sampled steps'
priorities after the update. The batch carries the steps' slots and their
importance weights ``(N P(i))^-beta``, divided by the batch's largest.

With ``experts`` it keeps, for each step, a teacher's action in the state the
step started from (``Batch.expert``; -1 where the teacher names none).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Batch:
    """A sampled batch as numpy arrays (first axis B)."""

    obs: np.ndarray
    labels: np.ndarray
    z: np.ndarray
    action: np.ndarray
    ret: np.ndarray
    """the n-step discounted reward sum G"""
    discount: np.ndarray
    """gamma^m where the target bootstraps, 0 after a terminal step"""
    next_obs: np.ndarray
    next_labels: np.ndarray
    next_z: np.ndarray
    next_mask: np.ndarray
    mask: np.ndarray | None = None
    """the valid actions at the sampled steps' own states"""
    earned: np.ndarray | None = None
    """the discounted task return the episode earned from the sampled step (-inf: not ended yet); ``returns`` only"""
    slots: tuple[np.ndarray, np.ndarray] | None = None
    """the sampled steps' ring rows and columns (:meth:`Replay.set_priorities`); prioritized samples only"""
    weights: np.ndarray | None = None
    """the importance weights of a prioritized sample (the largest is 1)"""
    expert: np.ndarray | None = None
    """a teacher's action at the sampled steps' states (-1: none); ``experts`` only"""


def small_int(n: int) -> type:
    """The smallest of int16, int32 and int64 that holds ``0..n-1``."""
    for kind in (np.int16, np.int32):
        if n <= np.iinfo(kind).max + 1:
            return kind
    return np.int64


class Replay:
    """A ring of ``capacity // num_envs`` steps of ``num_envs`` copies.

    ``obs_shape``/``obs_dtype`` are those of one window entry (``()``/int16: an
    observed cell); ``label_dtype`` and ``z_dtype`` must hold the label codes and
    product automaton states. With ``trap_flags``, :meth:`add` takes which
    terminated steps entered the trap (the rest are true terminals, value 0).

    Attributes:
        written: the number of steps written (all copies step together).
    """

    FIELDS = ("obs", "labels", "z", "action", "reward", "terminated", "ended",
              "next_obs", "next_labels", "next_z", "next_mask", "mask")

    def __init__(self, capacity: int, num_envs: int, p: int, k: int, num_actions: int, *,
                 obs_shape: tuple[int, ...] = (), obs_dtype=np.int16, label_dtype=np.int16, z_dtype=np.int16,
                 trap_flags: bool = False, returns: bool = False, bonus_apart: bool = False,
                 priorities: bool = False, experts: bool = False) -> None:
        self.num_envs = num_envs
        self.T = T = max(1, capacity // num_envs)
        N = num_envs
        self.obs = np.zeros((T, N, p, *obs_shape), dtype=obs_dtype)
        self.labels = np.zeros((T, N, k), dtype=label_dtype)
        self.z = np.zeros((T, N), dtype=z_dtype)
        self.action = np.zeros((T, N), dtype=small_int(num_actions))
        self.reward = np.zeros((T, N), dtype=np.float32)
        self.terminated = np.zeros((T, N), dtype=bool)
        self.ended = np.zeros((T, N), dtype=bool)
        self.next_obs = np.zeros((T, N, p, *obs_shape), dtype=obs_dtype)
        self.next_labels = np.zeros((T, N, k), dtype=label_dtype)
        self.next_z = np.zeros((T, N), dtype=z_dtype)
        self.next_mask = np.zeros((T, N, num_actions), dtype=bool)
        self.mask = np.ones((T, N, num_actions), dtype=bool)
        # Without trap flags every termination is the trap: one array serves both.
        self.trapped = np.zeros((T, N), dtype=bool) if trap_flags else self.terminated
        self.fields = self.FIELDS + (("trapped",) if trap_flags else ())
        self.task_reward = self.earned = None
        if returns:
            self.task_reward = np.zeros((T, N), dtype=np.float32)
            self.earned = np.full((T, N), -np.inf, dtype=np.float32)
            self.fields += ("task_reward", "earned")
        self.without_bonus = None
        if bonus_apart:
            self.without_bonus = np.zeros((T, N), dtype=np.float32)
            self.fields += ("without_bonus",)
        self.priority = self.row_priority = None
        if priorities:
            self.priority = np.zeros((T, N), dtype=np.float64)
            self.row_priority = np.zeros(T, dtype=np.float64)  # each row's sum over the copies
            self.fields += ("priority",)
        self.max_priority = 1.0
        self.expert = None
        if experts:
            self.expert = np.full((T, N), -1, dtype=np.int16)
            self.fields += ("expert",)
        self.written = 0

    @property
    def size(self) -> int:
        """Transitions held (all copies)."""
        return min(self.written, self.T) * self.num_envs

    def add(self, obs, labels, z, action, reward, terminated, ended, next_obs, next_labels, next_z, next_mask,
            trapped=None, task_reward=None, mask=None, without_bonus=None, expert=None) -> None:
        """Store one step of every copy (arrays with first axis N); ``trapped`` with ``trap_flags`` only,
        ``task_reward`` (the reward without any exploration bonus) with ``returns`` only; ``mask`` the
        valid actions at the step's start (every action when not given); ``without_bonus`` (``reward``
        less its exploration bonus; ``reward`` when not given) with ``bonus_apart`` only; ``expert`` (a
        teacher's actions, -1 for none) with ``experts`` only."""
        i = self.written % self.T
        if self.without_bonus is not None:
            self.without_bonus[i] = reward if without_bonus is None else without_bonus
        if self.earned is not None:
            self.task_reward[i] = reward if task_reward is None else task_reward
            self.earned[i] = -np.inf
        if self.expert is not None:
            self.expert[i] = -1 if expert is None else expert
        if trapped is not None:
            assert self.trapped is not self.terminated, "replay: trap flags given to a ring without them"
            self.trapped[i] = trapped
        self.obs[i] = obs
        self.labels[i] = labels
        self.z[i] = z
        self.action[i] = action
        self.reward[i] = reward
        self.terminated[i] = terminated
        self.ended[i] = ended
        self.next_obs[i] = next_obs
        self.next_labels[i] = next_labels
        self.next_z[i] = next_z
        self.next_mask[i] = next_mask
        self.mask[i] = True if mask is None else mask
        if self.priority is not None:
            # The largest priority given so far: a new step is replayed soon, whatever its error.
            self.priority[i] = self.max_priority
            self.row_priority[i] = self.priority[i].sum()
        self.written += 1

    def close_episodes(self, cols: np.ndarray, starts: np.ndarray, tail: np.ndarray, gamma: float) -> None:
        """Write the returns of the episodes that just ended in columns ``cols``.

        Copy ``cols[i]``'s episode began at step ``starts[i]`` (a value of :attr:`written`) and its
        last step is the newest one; ``tail[i]`` is the value after its end. Step t of an episode of
        L steps earns ``sum_{t <= j < L} gamma^(j - t) r_j + gamma^(L - t) tail``. An episode longer
        than the ring keeps the returns of the steps still held.
        """
        for e, start, end_value in zip(np.asarray(cols).tolist(), np.asarray(starts).tolist(),
                                       np.asarray(tail, dtype=np.float64).tolist()):
            L = min(self.written - int(start), self.T)
            if L <= 0:
                continue
            slots = np.arange(self.written - L, self.written) % self.T
            r = self.task_reward[slots, e].tolist()
            # A plain backward pass: one per finished episode, exact at any gamma and length.
            g = np.empty(L)
            acc = float(end_value)
            for t in range(L - 1, -1, -1):
                acc = r[t] + gamma * acc
                g[t] = acc
            self.earned[slots, e] = g

    def can_sample(self, n_step: int) -> bool:
        return self.written >= n_step

    def sample(self, batch: int, rng: np.random.Generator, n_step: int = 1, gamma: float = 0.99,
               terminal_value: float = 0.0, without_bonus: bool = False, beta: float | None = None) -> Batch:
        """``batch`` n-step samples (see the module docstring): uniform, or by priority with ``beta``.

        ``terminal_value`` is the value of the state after a step into the trap (the
        trap's value when the trap is treated as absorbing, else 0); after any other
        terminated step the value is 0. With ``without_bonus`` (a ring with ``bonus_apart``)
        the returns sum the replayed rewards less their exploration bonus. ``beta`` (a ring
        with ``priorities``) draws by priority, with importance weights of that exponent.
        """
        if without_bonus and self.without_bonus is None:
            raise ValueError("replay: the rewards without the bonus are kept only by a ring with bonus_apart")
        if beta is not None and self.priority is None:
            raise ValueError("replay: a prioritized sample needs a ring with priorities")
        assert self.can_sample(n_step), "replay: not enough steps for an n-step sample"
        lo = max(0, self.written - self.T)
        hi = self.written - n_step  # the last start whose n steps are all written
        weights = None
        if beta is None:
            t = rng.integers(lo, hi + 1, size=batch)
            e = rng.integers(0, self.num_envs, size=batch)
        else:
            t, e, weights = self._by_priority(batch, rng, lo, hi, float(beta))
        steps = (t[:, None] + np.arange(n_step)) % self.T  # (B, n)
        cols = e[:, None]
        rewards = (self.without_bonus if without_bonus else self.reward)[steps, cols].astype(np.float64)
        ended = self.ended[steps, cols]
        # alive[j]: no episode end among steps 0..j-1 of the window
        alive = np.ones_like(ended)
        if n_step > 1:
            alive[:, 1:] = np.cumprod(~ended[:, :-1], axis=1).astype(bool)
        powers = gamma ** np.arange(n_step)
        ret = (rewards * powers * alive).sum(axis=1)
        m = alive.sum(axis=1)  # steps folded in, 1..n
        last = steps[np.arange(batch), m - 1]
        term = self.terminated[last, e]
        discount = np.where(term, 0.0, gamma ** m)
        if terminal_value:
            trap = self.trapped[last, e]
            ret = ret + np.where(trap, gamma ** m * terminal_value, 0.0)
        first = steps[:, 0]
        return Batch(
            obs=self.obs[first, e],
            labels=self.labels[first, e],
            z=self.z[first, e],
            action=self.action[first, e],
            ret=ret,
            discount=discount,
            next_obs=self.next_obs[last, e],
            next_labels=self.next_labels[last, e],
            next_z=self.next_z[last, e],
            next_mask=self.next_mask[last, e],
            mask=self.mask[first, e],
            earned=None if self.earned is None else self.earned[first, e],
            slots=None if weights is None else (first, e),
            weights=weights,
            expert=None if self.expert is None else self.expert[first, e].astype(np.int64),
        )

    def _by_priority(self, batch: int, rng: np.random.Generator, lo: int, hi: int,
                     beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Starts ``t`` (absolute steps in ``lo..hi``) and columns ``e`` drawn by priority, and their weights."""
        T = self.T
        rows = self.row_priority.copy()
        rows[np.arange(hi + 1, self.written) % T] = 0.0  # starts whose n steps are not all written yet
        cum = np.cumsum(rows)
        row = np.minimum(np.searchsorted(cum, rng.random(batch) * cum[-1], side="right"), T - 1)
        within = np.cumsum(self.priority[row], axis=1)
        e = np.minimum((within <= (rng.random(batch) * within[:, -1])[:, None]).sum(axis=1), self.num_envs - 1)
        t = lo + (row - lo) % T  # the one start in lo..hi held in that row
        held = (hi + 1 - lo) * self.num_envs
        w = (held * self.priority[row, e] / cum[-1]) ** -beta
        return t, e, w / w.max()

    def set_priorities(self, slots: tuple[np.ndarray, np.ndarray], priority: np.ndarray) -> None:
        """Replace the priorities of the steps at ``slots`` (a prioritized :class:`Batch`'s)."""
        rows, cols = slots
        self.priority[rows, cols] = priority
        touched = np.unique(rows)
        self.row_priority[touched] = self.priority[touched].sum(axis=1)
        self.max_priority = max(self.max_priority, float(np.max(priority)))

    def state_dict(self) -> dict:
        """The ring's contents as numpy arrays (for a checkpoint)."""
        out = {name: getattr(self, name) for name in self.fields}
        out["written"] = self.written
        return out

    def load_state_dict(self, state: dict) -> None:
        for name in self.fields:
            if name in ("task_reward", "earned") and name not in state:
                # A checkpoint of a run without returns: the held episodes' returns stay unknown.
                continue
            if name == "without_bonus" and name not in state:
                # A checkpoint of a run that kept no bonus apart: its held steps keep the rewards they
                # were replayed with, their bonus included (the ring's newer steps have it apart).
                getattr(self, name)[...] = np.asarray(state["reward"])
                continue
            if name == "mask" and name not in state:
                continue  # an older checkpoint: rebuilt below from the steps before
            if name == "expert" and name not in state:
                continue  # a checkpoint of a run without a teacher's actions: its held steps have none (-1)
            if name == "priority" and name not in state:
                # A checkpoint of a run without priorities: its held steps start alike.
                self.priority[:min(int(state["written"]), self.T)] = 1.0
                continue
            target = getattr(self, name)
            src = np.asarray(state[name])
            if src.shape != target.shape:
                raise ValueError(f"replay field {name}: shape {src.shape}, expected {target.shape}")
            target[...] = src
        self.written = int(state["written"])
        if self.priority is not None:
            self.row_priority[...] = self.priority.sum(axis=1)
            self.max_priority = max(1.0, float(self.priority.max()))
        if "mask" not in state:
            self.mask[...] = self._masks_from_previous_steps()

    def _masks_from_previous_steps(self) -> np.ndarray:
        """Each held step's start mask as its column's previous step left it (every action after an
        episode end, and for the oldest step held)."""
        T, N = self.T, self.num_envs
        mask = np.ones_like(self.next_mask)
        held = min(self.written, T)
        for t in range(self.written - held + 1, self.written):
            i, prev = t % T, (t - 1) % T
            cont = ~self.ended[prev]
            mask[i, cont] = self.next_mask[prev, cont]
        return mask
