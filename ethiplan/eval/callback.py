"""Training's periodic greedy evaluation, as a callback of :func:`ethiplan.agent.train.train`.

The Stable-Baselines3 ``EvalCallback`` pattern: the learner knows nothing of
evaluation; every ``eval_every`` environment steps this callback rolls the
greedy network out from the spec's start (the same rollouts, verdicts and
figures as ``ethiplan eval``: :mod:`ethiplan.eval.episodes`), appends a row to
``eval.csv``, keeps the best policy so far by :func:`~ethiplan.eval.episodes.selection_key`
(written to ``policy.pt``), and stops the run once the greedy policy follows
the optimal cycle in ``eval_success`` of the episodes (``early_stop``) and
passes the audit below.

Each row records the evaluation's seed, episodes and steps, so
``ethiplan eval SPEC --run DIR --seed S --episodes E --steps T`` repeats it.

The periodic evaluations are short (a few optimal cycles), and a policy that
loops now and then passes them yet fails on the spec's full episode length.
So an evaluation that would stop the run or become the saved policy is first
*confirmed* by ``eval_confirm`` episodes of the spec's full length (its own
``eval.csv`` row, with those ``steps``): the run is solved only if they
satisfy the task in ``eval_success`` of the episodes with no violation, and
the lower of the two evaluations' violation-free and satisfaction rates enter
the policy's selection key. A confirmation only lowers a key, so the saved
policy is the best of all evaluations by their confirmed keys. With
``eval_reconfirm`` a clean confirmation is repeated on as many fresh episodes
(a row of its own, on a noise stream of its own) and the two draws' pooled
rates count: of the many candidates a run confirms, the luckiest draw would
otherwise decide.

An *audit* judges a policy on ``eval_audit`` episodes of the spec's full
length, the same fresh episodes for every policy judged, and lowers its key
to the audit's (:func:`~ethiplan.eval.episodes.confirmed_key`). An
evaluation that meets the criterion is audited before the early stop ends
the run: the run is solved there either way (``solved_at``), but where the
audit is not clean training goes on. Once the run ends, the audit takes the
last ``AUDIT_CANDIDATES`` clean candidates, best first, until no key left
unjudged can beat a judged one; the best by the audited keys becomes
``policy.pt``. A policy that breaks a hard norm in one episode of a hundred
passes 200 confirmation episodes about one time in seven; of the candidates
a run confirms, such a one would stop the run, or be saved ahead of a clean
one whose evaluations followed the optimal cycle a little less often.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ethiplan.agent.train import Callback
from ethiplan.eval.episodes import (
    Assessment,
    Criteria,
    Reference,
    assess,
    confirmed_key,
    criteria_for,
    default_eval_steps,
    is_clean,
    selection_key,
    upgraded_key,
)


# A second draw's seed is its first draw's plus this: outside the periodic evaluations' seeds
# (``seed_of``) for any run shorter than 2**32 evaluations.
REDRAW_OFFSET = 1 << 32
# The audit's seed is the run's first evaluation's plus this: outside the evaluations' seeds and
# their second draws'.
AUDIT_OFFSET = 2 << 32
# How many of the latest clean candidates the audit may judge.
AUDIT_CANDIDATES = 4


class PeriodicEvaluation(Callback):
    """What every periodic greedy evaluation shares: its schedule, its seeds and its record.

    A subclass sets ``cfg`` (the run's options), ``folder`` (or None) and
    ``steps`` (steps per evaluation episode), and implements
    :meth:`run_evaluation`, which rolls the network out and hands the rates to
    :meth:`record`.
    """

    cfg: object
    folder: object
    steps: int
    _last: int | None = None

    def on_training_start(self, trainer) -> None:
        self._last = trainer.env_steps
        self.note_clean(trainer)

    @staticmethod
    def note_clean(trainer) -> None:
        """Tell the trainer whether its best evaluation so far is clean (its self-imitation term waits for one)."""
        trainer.found_clean_policy = trainer.best_key is not None and is_clean(tuple(trainer.best_key))

    def on_step(self, trainer) -> str | None:
        cfg = self.cfg
        if cfg.eval_every <= 0 or trainer.env_steps - self._last < cfg.eval_every:
            return None
        self._last = trainer.env_steps
        self.run_evaluation(trainer)
        if cfg.early_stop and trainer.stop_ready:
            return "solved"
        return None

    def run_evaluation(self, trainer) -> dict:
        raise NotImplementedError

    def seed_of(self, evaluation: int) -> int:
        """The noise seed of the run's ``evaluation``-th evaluation (0-based)."""
        return int(self.cfg.seed) * 7919 + evaluation + 1

    def row(self, trainer, seed: int, rates: dict, optimal_cycle_length: float, *, episodes: int | None = None,
            steps: int | None = None) -> dict:
        """An ``eval.csv`` row (``best`` still unset) of an evaluation of the trainer's network."""
        return {"env_steps": trainer.env_steps, "updates": trainer.updates,
                "seconds": round(trainer.elapsed_seconds(), 3), "seed": seed,
                "episodes": int(self.cfg.eval_episodes if episodes is None else episodes),
                "steps": self.steps if steps is None else int(steps),
                **{k: _rounded(v) for k, v in rates.items()}, "optimal_cycle_length": optimal_cycle_length}

    def record(self, trainer, seed: int, rates: dict, key: tuple, optimal_cycle_length: float, met: bool,
               confirmations: Sequence[dict] = (), net=None, stop: bool | None = None) -> dict:
        """The evaluation's ``eval.csv`` row; keeps the best policy by ``key`` and marks the run solved if ``met``.

        ``confirmations`` (``eval.csv`` rows, ``best`` 0) are written right after it; ``net`` is
        the network evaluated (the trainer's own by default), whose weights a best row keeps;
        ``stop`` (``met`` by default) lets the early stop end the run.
        """
        row = self.row(trainer, seed, rates, optimal_cycle_length)
        if trainer.average is not None:
            # Not an eval.csv column (its columns are fixed): the saved row in policy.pt and run.json says it.
            row["weights"] = "average" if net is trainer.average else "latest"
        best = trainer.best_key is None or key > tuple(trainer.best_key)
        row["best"] = int(best)
        if best:
            trainer.best_key = key
            trainer.best_row = dict(row)
            weights = (trainer.net if net is None else net).state_dict()
            trainer.best_state = {k: v.detach().cpu().clone() for k, v in weights.items()}
        trainer.last_eval = dict(row)
        self.note_clean(trainer)
        if trainer.solved_at is None and met:
            trainer.solved_at = (trainer.env_steps, trainer.elapsed_seconds())
        if met if stop is None else stop:
            trainer.stop_ready = True
        if self.folder is not None:
            self.folder.append_eval(row)
            for confirmation in confirmations:
                self.folder.append_eval({**confirmation, "best": 0, "confirmation": True})
            if best:
                self.folder.save_policy(trainer)
        return row


class EvalCallback(PeriodicEvaluation):
    """Periodic greedy evaluation, best-policy selection and the early stop (module docstring).

    Args:
        spec, product: the spec trained on and its product.
        reference: the optimum (:func:`~ethiplan.eval.episodes.reference_of`).
        options: the run's resolved training options.
        folder: the run folder to write ``eval.csv`` and ``policy.pt`` to, or None.
        shield: the shield the training runs under, if any (evaluations use it too).
    """

    def __init__(self, spec, product, reference: Reference, options, *, folder=None, shield=None) -> None:
        self.spec, self.product, self.reference, self.cfg = spec, product, reference, options
        self.folder, self.shield = folder, shield
        self.random_steps = int(options.eval_random_steps)
        self.criteria: Criteria = criteria_for(reference, self.random_steps, tolerance=options.eval_tolerance,
                                               min_cycles=options.eval_cycles, steps=options.steps)
        self.steps = (int(options.eval_steps) if options.eval_steps > 0 else
                      default_eval_steps(reference, self.criteria, self.random_steps, max(int(options.steps), 1)))
        # Confirmations run the spec's full episodes; none where the evaluation already does.
        full = int(options.steps)
        self.confirm_steps = full if options.eval_confirm > 0 and full > self.steps else 0
        self.audit_steps = max(full, self.steps)

    def on_training_start(self, trainer) -> None:
        super().on_training_start(trainer)
        if trainer.best_key is not None:  # a run resumed from an earlier version's checkpoint
            trainer.best_key = upgraded_key(trainer.best_key, self.cfg.eval_success)
            self.note_clean(trainer)

    # -- evaluations --------------------------------------------------------

    def evaluate(self, trainer, *, seed: int, weights: dict | None = None, net=None, episodes: int | None = None,
                 steps: int | None = None) -> tuple[Assessment, object]:
        """Greedy rollouts of the trainer's network (or of ``net``, loaded with ``weights``), judged:
        ``(assessment, rollouts)``.

        ``episodes`` and ``steps`` default to the periodic evaluation's."""
        from ethiplan.agent.policy import NetworkPolicy
        from ethiplan.envs.rollout import rollout_spec

        net = trainer.net if net is None else net
        saved = None
        if weights is not None:
            saved = {k: v.detach().clone() for k, v in net.state_dict().items()}
            net.load_state_dict(weights)
        net.eval()
        try:
            policy = NetworkPolicy(net, trainer.shape, num_cells=self.product.num_cells, device=trainer.device)
            ro = rollout_spec(self.spec, self.product, policy,
                              episodes=int(self.cfg.eval_episodes if episodes is None else episodes),
                              steps=self.steps if steps is None else int(steps),
                              random_steps=self.random_steps, seed=seed, shield=self.shield)
        finally:
            net.train()
            if saved is not None:
                net.load_state_dict(saved)
        return assess(self.spec, self.product, ro, self.reference, self.criteria, gamma=float(self.cfg.gamma)), ro

    def run_evaluation(self, trainer) -> dict:
        """One periodic evaluation: its ``eval.csv`` row, the best-policy record and the early stop.

        The evaluation is confirmed on full-length episodes (module docstring) when it
        meets the criterion or would become the saved policy.
        """
        seed = self.seed_of(trainer.evals)
        assessment, _ = self.evaluate(trainer, seed=seed)
        trainer.evals += 1
        rates = assessment.summary.rates()
        key = selection_key(rates, self.cfg.eval_success)
        net = trainer.net
        if trainer.average is not None and trainer.found_clean_policy:
            # The moving average of the weights, on the same episodes: it smooths out the noise of the
            # latest gradient steps, which on long routes with a small step cost exceeds the action gaps.
            # Only once a policy satisfies the task cleanly: the search is then for the optimal route
            # among routes that differ by a few steps, and an earlier evaluation would cost time for nothing.
            a_rates = self.evaluate(trainer, seed=seed, net=trainer.average)[0].summary.rates()
            a_key = selection_key(a_rates, self.cfg.eval_success)
            if a_key > key:
                rates, key, net = a_rates, a_key, trainer.average
        met = rates["success_rate"] >= self.cfg.eval_success
        cycle = _rounded(self.reference.round_length)
        confirmations = []
        # Every candidate for the saved policy is confirmed, not only the clean ones: an unconfirmed
        # key would outrank confirmed ones whose short evaluations were no better.
        wanted = met or trainer.best_key is None or key > tuple(trainer.best_key)
        if wanted and self.confirm_steps > 0:
            c_rates = self.confirm(trainer, net, cycle, confirmations)
            c_key = selection_key(c_rates, self.cfg.eval_success)
            if is_clean(c_key) and self.cfg.eval_reconfirm:
                # Of the many candidates a run confirms, the one whose draw of 100 episodes was luckiest
                # would stop it or be saved; fresh episodes pooled with the first draw tell a policy at
                # the criterion's edge from one well inside it.
                a_rates = self.confirm(trainer, net, cycle, confirmations, redraw=True)
                c_key = selection_key(pooled_rates(c_rates, a_rates), self.cfg.eval_success)
            met = met and is_clean(c_key)
            key = confirmed_key(key, c_key)
        audit = None
        if (met and self.cfg.early_stop and self.cfg.eval_audit > 0 and is_clean(key)
                and (trainer.best_key is None or key > tuple(trainer.best_key))):
            # The run would stop here: the audit first (module docstring). The run is solved either
            # way, at the criterion; where the audit fails, training goes on.
            key, audit = self.audit(trainer, key, net=net)
            confirmations.append({**audit, "audit": True})
            trainer.audits += 1
        # With the audit, only a clean audit stops the run: an evaluation that meets the criterion
        # with a key outside the clean tier (a violation in its own episodes) is never audited, and
        # stopping there would save another policy than the one that met it.
        audited = self.cfg.eval_audit > 0 and self.cfg.early_stop
        passed = audit is not None and is_clean(key) if audited else True
        row = self.record(trainer, seed, rates, key, cycle, met=met, confirmations=confirmations, net=net,
                          stop=met and passed)
        if row["best"] and is_clean(key) and self.cfg.eval_audit > 0:
            candidate = {"key": [float(x) for x in key], "row": trainer.best_row, "net": trainer.best_state}
            if audit is not None:
                candidate["audit"] = audit
            trainer.candidates = [*trainer.candidates, candidate][-AUDIT_CANDIDATES:]
        return row

    def audit(self, trainer, key: tuple, *, weights: dict | None = None, net=None) -> tuple[tuple, dict]:
        """A policy judged on the audit's episodes: ``key`` lowered to the audit's, and the audit's ``eval.csv`` row."""
        episodes, seed = int(self.cfg.eval_audit), self.seed_of(0) + AUDIT_OFFSET
        assessment, _ = self.evaluate(trainer, seed=seed, weights=weights, net=net, episodes=episodes,
                                      steps=self.audit_steps)
        rates = assessment.summary.rates()
        audited = confirmed_key(tuple(key), selection_key(rates, self.cfg.eval_success))
        return audited, self.row(trainer, seed, rates, _rounded(self.reference.round_length), episodes=episodes,
                                 steps=self.audit_steps)

    def on_training_end(self, trainer) -> None:
        """The audit of the last clean candidates (module docstring): the best by their audited keys is saved."""
        if self.cfg.eval_audit <= 0 or not trainer.candidates:
            return
        chosen, chosen_key, rows = None, None, []
        for candidate in sorted(trainer.candidates, key=lambda c: tuple(c["key"]), reverse=True):
            if chosen_key is not None and tuple(candidate["key"]) <= chosen_key:
                break  # an audit only lowers a key: this one and those after it cannot win
            if candidate.get("audit") is None:  # else judged already: at the stop, or at a resumed run's end
                key, candidate["audit"] = self.audit(trainer, tuple(candidate["key"]), weights=candidate["net"])
                candidate["key"] = [float(x) for x in key]
                rows.append(candidate)
            if chosen_key is None or tuple(candidate["key"]) > chosen_key:
                chosen, chosen_key = candidate, tuple(candidate["key"])
        if (not any(c["row"]["seed"] == trainer.best_row["seed"] for c in trainer.candidates)
                and tuple(trainer.best_key) > chosen_key):
            chosen = None  # a resumed run's later best, though not clean, outranks every audited one
        if chosen is not None and chosen not in rows:
            rows.append(chosen)  # its audit's row again, so that eval.csv's last best row is the saved policy's
        rows.sort(key=lambda c: c is chosen)
        trainer.audits += len(rows)
        if self.folder is not None:
            for candidate in rows:
                self.folder.append_eval({**candidate["audit"], "best": int(candidate is chosen), "audit": True})
        if chosen is None:
            return
        trainer.best_key, trainer.best_state = chosen_key, chosen["net"]
        trainer.best_row = {**chosen["row"], "audit": {k: chosen["audit"][k] for k in (
            "seed", "episodes", "steps", "satisfaction_rate", "violation_free_rate", "violations")}}
        self.note_clean(trainer)

    def confirm(self, trainer, net, cycle, rows: list, *, redraw: bool = False) -> dict:
        """``eval_confirm`` greedy episodes of the spec's full length: their rates (their row goes to ``rows``).

        With ``redraw``, a second draw of the confirmation in ``rows[-1]``, on its
        seed plus ``REDRAW_OFFSET``: it is counted apart from the evaluations
        (``trainer.redraws``), so it does not move the seeds of later ones (a
        rejected draw can still change which later evaluations are confirmed).
        """
        c_seed = rows[-1]["seed"] + REDRAW_OFFSET if redraw else self.seed_of(trainer.evals)
        c_episodes = int(self.cfg.eval_confirm)
        c_assessment, _ = self.evaluate(trainer, seed=c_seed, net=net, episodes=c_episodes,
                                        steps=self.confirm_steps)
        if redraw:
            trainer.redraws += 1
        else:
            trainer.evals += 1
        c_rates = c_assessment.summary.rates()
        rows.append(self.row(trainer, c_seed, c_rates, cycle, episodes=c_episodes, steps=self.confirm_steps))
        return c_rates


def pooled_rates(first: dict, second: dict) -> dict:
    """The rates a selection key takes from a confirmation, over two equally long draws of episodes."""
    return {**first, **{k: (first[k] + second[k]) / 2 for k in ("satisfaction_rate", "violation_free_rate")}}


def _rounded(x):
    if isinstance(x, float):
        return x if math.isnan(x) else round(x, 6)
    return x
