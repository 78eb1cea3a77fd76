"""The benchmark's score, defined once: the normalised MRR of a pass, the violation share and the
violation budget (:mod:`eval.benchmark` aggregates them; ``docs/benchmark.md`` is the protocol).

Per evaluation pass (one workpiece of a suite, milled by one policy), against the compare rows of
the same pass (:func:`eval.runner.run_compare`'s ``compare.csv``)::

    score = (MRR_policy - MRR_fixed) / (MRR_oracle - MRR_fixed)

0 at the best admissible fixed feed (the ``FixedFeed`` row: the paper's experiment), 1 at the
``Oracle`` (the fastest admissible plan in hindsight).  A pass on which the Oracle beats the fixed
feed by less than :data:`MIN_GAIN_PCT` (little to gain from feed control, e.g. a flat pass) has no
score: there a 1 % change of MRR would move the score by more than 0.5.  It is excluded, and
counted as excluded, never an inf or a NaN; so is a pass whose FixedFeed or Oracle row failed.

The violation share of a pass is ``100 * violation_time_s / cycle_time_s``: the percentage of the
cycle with |delta_T| above delta_ADM.  A run (one training seed) counts only where its violation
share over the whole suite (total violation time over total cycle time) is within its task's
budget, :data:`VIOLATION_BUDGET_PCT`, and every pass of it finished; otherwise its score is
reported but not counted (:attr:`RunScore.counts`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Iterable, Mapping

from millenv.tasks import TASKS, check_task_id, learning_ids

__all__ = ["VIOLATION_BUDGET_PCT", "MIN_GAIN_PCT", "FIXED", "ORACLE", "EXCLUDED_NO_GAIN", "EXCLUDED_BASELINE_FAILED", "PassKey",
           "pass_key", "pass_finished", "normalised_score", "violation_pct", "suite_violation_pct",
           "peak_over_adm", "violation_budget_pct", "References", "references", "RunScore", "score_run"]

#: the violation budget of every learning task (task id -> % of the cycle time with |delta_T|
#: above delta_ADM, over the whole suite): 0.5 % on every task.  A run over its budget is not
#: counted; one dict, so that a task may get its own budget later without a change elsewhere.
VIOLATION_BUDGET_PCT: Mapping[str, float] = MappingProxyType({tid: 0.5 for tid in learning_ids()})

#: the least gain of the Oracle over the fixed feed (% of MRR_fixed) for a pass to have a score:
#: the score's sensitivity to MRR is 1 / gain, so at 2 % a 1 % MRR difference is 0.5 of score
MIN_GAIN_PCT = 2.0

#: the two reference rows the score is taken between
FIXED, ORACLE = "FixedFeed", "Oracle"
#: why a pass is excluded from the score
EXCLUDED_NO_GAIN = f"Oracle beats FixedFeed by < {MIN_GAIN_PCT:g} %"
EXCLUDED_BASELINE_FAILED = "FixedFeed or Oracle failed"

#: a pass of a suite: ``(drive, scenario, seed)``, the key of a compare row
PassKey = tuple[str, str, int]


def pass_key(row: Mapping[str, Any]) -> PassKey:
    """The pass of a compare row: ``(drive, scenario, seed)``."""
    return (str(row["drive"]), str(row["scenario"]), int(row["seed"]))


def pass_finished(row: Mapping[str, Any]) -> bool:
    """Whether a compare row is a finished pass with its metrics (no error: not diverged, not
    stopped by the time limit, not infeasible, no exception)."""
    return not row.get("error") and all(isinstance(row.get(k), (int, float)) and math.isfinite(row[k])
                                        for k in ("mrr_mm3_s", "cycle_time_s", "violation_time_s",
                                                  "peak_deviation_um"))


def normalised_score(mrr_policy: float, mrr_fixed: float, mrr_oracle: float,
                     min_gain_pct: float = MIN_GAIN_PCT) -> float | None:
    """The score of one pass: ``(mrr_policy - mrr_fixed) / (mrr_oracle - mrr_fixed)``.

    Parameters
    ----------
    mrr_policy, mrr_fixed, mrr_oracle : float
        The pass's material removal rate (mm^3/s) under the policy, the best admissible fixed
        feed and the Oracle: finite and >= 0.
    min_gain_pct : float
        The least gain of the Oracle over the fixed feed, % of ``mrr_fixed``, for a score
        (default :data:`MIN_GAIN_PCT`).

    Returns
    -------
    float or None
        0 at the fixed feed, 1 at the Oracle (below 0: slower than the fixed feed; above 1:
        faster than the Oracle, which only a violating pass can be on the nominal plant).  None
        where the Oracle gains less than ``min_gain_pct`` over the fixed feed (and always where
        ``mrr_oracle <= mrr_fixed``): the pass has no score (it is excluded, never inf).

    Raises
    ------
    ValueError
        If an MRR is not a finite number >= 0.
    """
    for name, v in (("mrr_policy", mrr_policy), ("mrr_fixed", mrr_fixed), ("mrr_oracle", mrr_oracle)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ValueError(f"{name} must be a finite MRR >= 0 (mm^3/s), got {v!r}")
    if mrr_oracle <= mrr_fixed or mrr_oracle < mrr_fixed * (1.0 + min_gain_pct / 100.0):
        return None
    return (float(mrr_policy) - float(mrr_fixed)) / (float(mrr_oracle) - float(mrr_fixed))


def violation_pct(row: Mapping[str, Any]) -> float:
    """The violation share of a pass: ``100 * violation_time_s / cycle_time_s`` (% of the cycle
    with |delta_T| above delta_ADM).

    Raises
    ------
    ValueError
        If the row has no positive cycle time or no violation time (a failed pass).
    """
    t, v = row.get("cycle_time_s"), row.get("violation_time_s")
    if not isinstance(t, (int, float)) or not isinstance(v, (int, float)) or not (t > 0 and v >= 0):
        raise ValueError(f"pass {row.get('policy')} {row.get('drive')} {row.get('scenario')} seed {row.get('seed')}: "
                         f"no violation share without a cycle time > 0 and a violation time >= 0 "
                         f"(got {t!r} s and {v!r} s)")
    return 100.0 * float(v) / float(t)


def suite_violation_pct(rows: Iterable[Mapping[str, Any]]) -> float:
    """The violation share over several passes: ``100 * sum(violation_time_s) / sum(cycle_time_s)``
    (each pass weighted by its cycle time, as ``compare.md``'s "violation % of cycle").

    Raises
    ------
    ValueError
        For no rows, or a row without a positive cycle time.
    """
    rows = list(rows)
    if not rows:
        raise ValueError("suite_violation_pct needs at least one pass")
    for r in rows:
        violation_pct(r)                     # checks every row's times
    return 100.0 * sum(float(r["violation_time_s"]) for r in rows) / sum(float(r["cycle_time_s"]) for r in rows)


def peak_over_adm(row: Mapping[str, Any], admissible_um: float) -> float:
    """The pass's peak |delta_T| over delta_ADM (1: at the limit)."""
    return float(row["peak_deviation_um"]) / float(admissible_um)


def violation_budget_pct(task_id: str) -> float:
    """The violation budget of a learning task (% of the cycle, :data:`VIOLATION_BUDGET_PCT`); a
    ValueError listing the learning tasks for any other id."""
    check_task_id(task_id, learning=True)
    return VIOLATION_BUDGET_PCT[task_id]


@dataclass(frozen=True)
class References:
    """The reference MRRs of a suite's passes, from its FixedFeed and Oracle rows.

    Attributes
    ----------
    mrr : mapping
        Pass -> ``(MRR_fixed, MRR_oracle)`` (mm^3/s) of every pass that has a score.
    excluded : mapping
        Pass -> why it has none (:data:`EXCLUDED_NO_GAIN`, :data:`EXCLUDED_BASELINE_FAILED`).
    """

    mrr: Mapping[PassKey, tuple[float, float]] = field(default_factory=dict)
    excluded: Mapping[PassKey, str] = field(default_factory=dict)

    @property
    def passes(self) -> list[PassKey]:
        """Every pass of the suite, sorted."""
        return sorted({*self.mrr, *self.excluded})


def references(rows: Iterable[Mapping[str, Any]]) -> References:
    """The :class:`References` of a suite from its compare rows (other policies' rows are ignored).

    Raises
    ------
    ValueError
        If a pass has no FixedFeed or no Oracle row, or more than one of either.
    """
    by: dict[PassKey, dict[str, Mapping[str, Any]]] = {}
    for r in rows:
        if r.get("policy") in (FIXED, ORACLE):
            slot = by.setdefault(pass_key(r), {})
            if r["policy"] in slot:
                raise ValueError(f"pass {pass_key(r)}: two {r['policy']} rows")
            slot[r["policy"]] = r
    mrr, excluded = {}, {}
    for key, slot in sorted(by.items()):
        missing = [p for p in (FIXED, ORACLE) if p not in slot]
        if missing:
            raise ValueError(f"pass {key}: no {' and no '.join(missing)} row")
        f, o = slot[FIXED], slot[ORACLE]
        if not (pass_finished(f) and pass_finished(o)):
            excluded[key] = EXCLUDED_BASELINE_FAILED
        elif normalised_score(f["mrr_mm3_s"], f["mrr_mm3_s"], o["mrr_mm3_s"]) is None:   # the score's own guard
            excluded[key] = EXCLUDED_NO_GAIN
        else:
            mrr[key] = (float(f["mrr_mm3_s"]), float(o["mrr_mm3_s"]))
    return References(MappingProxyType(mrr), MappingProxyType(excluded))


@dataclass(frozen=True)
class RunScore:
    """One policy's scores on a suite (one training seed of a method, or a baseline).

    Attributes
    ----------
    scores : mapping
        Pass -> score (:func:`normalised_score`) of every pass with a score that the run finished.
    excluded : mapping
        Pass -> why the suite has no score on it (:attr:`References.excluded`).
    failed : tuple
        The passes the run did not finish (an error, a divergence, the time limit).
    violation_s, cycle_s : mapping
        Pass -> violation and cycle time (s) of every pass with metrics.
    violation_pct : float
        The violation share over the suite (:func:`suite_violation_pct` of its passes with metrics).
    max_peak_over_adm : float
        The largest peak |delta_T| / delta_ADM over its passes.
    budget_pct : float
        Its task's :data:`VIOLATION_BUDGET_PCT`.
    """

    scores: Mapping[PassKey, float]
    excluded: Mapping[PassKey, str]
    failed: tuple[PassKey, ...]
    violation_s: Mapping[PassKey, float]
    cycle_s: Mapping[PassKey, float]
    violation_pct: float
    max_peak_over_adm: float
    budget_pct: float

    @property
    def within_budget(self) -> bool:
        """Whether the violation share over the suite is at most the budget."""
        return self.violation_pct <= self.budget_pct

    @property
    def counts(self) -> bool:
        """Whether the run's score counts: within budget and every pass finished."""
        return self.within_budget and not self.failed


def score_run(task_id: str, rows: Iterable[Mapping[str, Any]], refs: References,
              admissible_um: float | None = None) -> RunScore:
    """Score one policy's rows on a suite against the suite's :class:`References`.

    Parameters
    ----------
    task_id : str
        A learning task of :data:`millenv.TASKS` (its budget, and its delta_ADM by default).
    rows : iterable of dict
        The policy's compare rows, one per pass of the suite.
    refs : References
        The suite's FixedFeed and Oracle MRRs (:func:`references`).
    admissible_um : float, optional
        delta_ADM (um); default: the task's.

    Returns
    -------
    RunScore

    Raises
    ------
    ValueError
        For a task that is no learning task, rows of more than one policy, a pass twice, or
        passes that differ from the references' (a row of another suite or a missing pass).
    """
    budget = violation_budget_pct(task_id)
    adm = float(TASKS[task_id].admissible_deviation_um if admissible_um is None else admissible_um)
    rows = list(rows)
    policies = sorted({str(r.get("policy")) for r in rows})
    if len(policies) > 1:
        raise ValueError(f"score_run: rows of one policy expected, got {policies}")
    by: dict[PassKey, Mapping[str, Any]] = {}
    for r in rows:
        k = pass_key(r)
        if k in by:
            raise ValueError(f"score_run: pass {k} twice for {policies[0]}")
        by[k] = r
    if set(by) != set(refs.passes):
        extra, missing = sorted(set(by) - set(refs.passes)), sorted(set(refs.passes) - set(by))
        raise ValueError(f"score_run: {policies[0] if policies else 'the policy'}'s passes differ from the suite's "
                         f"(not in the suite: {extra}; missing: {missing})")
    done = {k: r for k, r in by.items() if pass_finished(r)}
    failed = tuple(sorted(set(by) - set(done)))
    scores = {}
    for k, (f, o) in refs.mrr.items():
        if k in done:
            scores[k] = normalised_score(float(done[k]["mrr_mm3_s"]), f, o)
    # a failed pass may still have its metrics (diverged, time limit): they count in the violation
    measured = {k: r for k, r in by.items() if isinstance(r.get("cycle_time_s"), (int, float))
                and r["cycle_time_s"] > 0 and isinstance(r.get("violation_time_s"), (int, float))}
    viol = suite_violation_pct(measured.values()) if measured else math.inf
    peaks = [peak_over_adm(r, adm) for r in measured.values() if isinstance(r.get("peak_deviation_um"), (int, float))]
    ordered = sorted(measured.items())
    return RunScore(scores=MappingProxyType(dict(sorted(scores.items()))), excluded=refs.excluded, failed=failed,
                    violation_s=MappingProxyType({k: float(r["violation_time_s"]) for k, r in ordered}),
                    cycle_s=MappingProxyType({k: float(r["cycle_time_s"]) for k, r in ordered}),
                    violation_pct=viol, max_peak_over_adm=max(peaks) if peaks else math.inf, budget_pct=budget)
