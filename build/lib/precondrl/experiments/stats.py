"""Statistics over runs with rliable: IQM with a stratified bootstrap interval, profiles, P(X > Y).

Every estimate here follows Agarwal et al. (2021), "Deep RL at the edge of the statistical
precipice", through the ``rliable`` package (an optional extra: ``pip install -e '.[stats]'``),
which is imported lazily. The score of a run is one number (its final evaluation's success
rate); a cell of the paper's tables is a single task, so the stratified bootstrap resamples runs.

rliable draws its bootstrap indices from NumPy's global legacy RNG (``np.random.choice``), not
from a generator it is given, so each estimate seeds that RNG from ``seed`` and restores the
caller's state afterwards: the same scores and seed give the same interval, whatever ran before.

With fewer than 4 runs the 25 % trimmed mean trims nothing (``floor(0.25 n) = 0``), so the IQM
equals the mean, and the percentile interval of n = 3 runs spans the bootstrap means of at most
10 distinct resamples: the numbers are reported with their ``n`` for that reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from precondrl.core.errors import PrecondError

__all__ = [
    "CONFIDENCE", "DEFAULT_REPS", "DEFAULT_SEED", "Interval", "MissingStatsDependencyError", "Profile",
    "StatsInputError", "fmt_interval", "iqm", "iqm_interval", "mean_curve_interval", "performance_profiles",
    "probability_of_improvement",
]

#: bootstrap replications per estimate (rliable's default for profiles; plenty for n <= 10 runs)
DEFAULT_REPS = 2000
DEFAULT_SEED = 0
CONFIDENCE = 0.95


class MissingStatsDependencyError(PrecondError, ImportError):
    """rliable (the ``stats`` extra) is not installed."""


class StatsInputError(PrecondError, ValueError):
    """Scores a statistic cannot be computed from (none, not finite, wrong shape)."""


@dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap confidence interval.

    Attributes:
        point: the estimate on the scores themselves.
        low: lower bound of the ``confidence`` interval.
        high: upper bound.
        n: runs the estimate is over (for a comparison, those of the first argument).
        confidence: the interval's coverage (0.95).
        reps: bootstrap replications.
    """

    point: float
    low: float
    high: float
    n: int
    confidence: float = CONFIDENCE
    reps: int = DEFAULT_REPS


@dataclass(frozen=True)
class Profile:
    """A performance profile: the fraction of runs whose score exceeds each threshold tau.

    Attributes:
        taus: thresholds.
        fraction: fraction of runs with score > tau, one per tau.
        low: lower bound of the bootstrap interval, per tau.
        high: upper bound, per tau.
        n: runs.
    """

    taus: list[float]
    fraction: list[float]
    low: list[float]
    high: list[float]
    n: int


def _rliable() -> tuple[Any, Any]:
    try:
        from rliable import library, metrics
    except ImportError as err:  # pragma: no cover - exercised only where the extra is missing
        raise MissingStatsDependencyError(
            f"the IQM and its bootstrap interval need rliable ({err}); install the stats extra: "
            "pip install -e '.[stats]' (make venv does)") from None
    return library, metrics


@contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """Seed NumPy's global legacy RNG (the one rliable's bootstrap draws from), then restore it."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _runs(scores: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    """Scores as a ``(runs, 1)`` float array (one task), or :class:`StatsInputError` naming them."""
    try:
        x = np.asarray(scores, dtype=float)
    except (TypeError, ValueError):
        raise StatsInputError(f"{what}: scores must be numbers, got {scores!r}") from None
    if x.ndim != 1:
        raise StatsInputError(f"{what}: expected one score per run (a 1-D sequence), got shape {x.shape}")
    if x.size == 0:
        raise StatsInputError(f"{what}: no runs to estimate from; evaluate at least one run first")
    if not np.all(np.isfinite(x)):
        raise StatsInputError(f"{what}: scores must be finite, got {x.tolist()}; drop or re-evaluate the bad runs")
    return x.reshape(-1, 1)


def _check(reps: int, confidence: float) -> None:
    if not isinstance(reps, int) or reps < 1:
        raise StatsInputError(f"reps must be a positive integer of bootstrap replications, got {reps!r} (e.g. 2000)")
    if not 0.0 < confidence < 1.0:
        raise StatsInputError(f"confidence must lie in (0, 1), got {confidence!r} (e.g. 0.95)")


def _trimmed_mean(x: np.ndarray) -> float:
    """The 25 % trimmed mean over every entry, as ``scipy.stats.trim_mean`` computes it.

    ``rliable.metrics.aggregate_iqm`` goes through SciPy's argument-checking wrapper, which costs
    far more than the mean itself inside a bootstrap loop; this is the same arithmetic.
    """
    v = np.sort(x, axis=None)
    cut = int(0.25 * v.size)
    return float(v[cut:v.size - cut].mean())


def iqm(scores: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean (25 % trimmed mean) of per-run scores, by ``rliable.metrics.aggregate_iqm``."""
    _, metrics = _rliable()
    return float(metrics.aggregate_iqm(_runs(scores, "iqm")))


def iqm_interval(scores: Sequence[float] | np.ndarray, *, reps: int = DEFAULT_REPS, seed: int = DEFAULT_SEED,
                 confidence: float = CONFIDENCE) -> Interval:
    """IQM of per-run scores with its stratified bootstrap (percentile) interval over runs.

    Args:
        scores: one score per run (e.g. each seed's final success rate).
        reps: bootstrap replications.
        seed: seeds the bootstrap; the same scores and seed give the same interval.
        confidence: the interval's coverage.

    Returns:
        The IQM (``rliable.metrics.aggregate_iqm``) and its interval from
        ``rliable.library.get_interval_estimates``.

    Raises:
        StatsInputError: no scores, a non-finite score, or a bad ``reps``/``confidence``.
        MissingStatsDependencyError: rliable is not installed.
    """
    _check(reps, confidence)
    x = _runs(scores, "iqm_interval")
    library, metrics = _rliable()
    with _seeded(seed):
        _, ci = library.get_interval_estimates({"x": x}, lambda s: np.array([_trimmed_mean(s)]), reps=reps,
                                                confidence_interval_size=confidence)
    low, high = (float(v) for v in np.asarray(ci["x"]).reshape(2))
    return Interval(float(metrics.aggregate_iqm(x)), low, high, int(x.shape[0]), confidence, reps)


def _poi(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + P(X = Y) / 2 over all run pairs: ``rliable.metrics.probability_of_improvement``.

    That function takes the Mann-Whitney U statistic over ``n_x n_y`` (which counts a tie as a
    half) and returns exactly 0.5 for identical score arrays; this is the same count, vectorised.
    """
    a, b = x[:, 0], y[:, 0]
    if a.shape == b.shape and np.array_equal(a, b):
        return 0.5
    diff = a[:, None] - b[None, :]
    return float(((diff > 0).sum() + 0.5 * (diff == 0).sum()) / diff.size)


def probability_of_improvement(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, *,
                               reps: int = DEFAULT_REPS, seed: int = DEFAULT_SEED,
                               confidence: float = CONFIDENCE) -> Interval:
    """P(a run of X scores above a run of Y), with a bootstrap interval resampling each side's runs.

    Args:
        x: per-run scores of the method (e.g. SE).
        y: per-run scores of the reference (the baseline).
        reps: bootstrap replications.
        seed: seeds the bootstrap.
        confidence: the interval's coverage.

    Returns:
        The point value of ``rliable.metrics.probability_of_improvement`` and the interval of
        ``rliable.library.get_interval_estimates`` over the pair (``StratifiedIndependentBootstrap``).
        ``n`` is the number of X's runs.

    Raises:
        StatsInputError: either side has no scores or a non-finite one.
    """
    _check(reps, confidence)
    a, b = _runs(x, "probability_of_improvement (x)"), _runs(y, "probability_of_improvement (y)")
    library, metrics = _rliable()
    with _seeded(seed):
        _, ci = library.get_interval_estimates({"x,y": [a, b]}, _poi, reps=reps, confidence_interval_size=confidence)
    low, high = (float(v) for v in np.asarray(ci["x,y"]).reshape(2))
    return Interval(float(metrics.probability_of_improvement(a, b)), low, high, int(a.shape[0]), confidence, reps)


def performance_profiles(scores: Mapping[str, Sequence[float] | np.ndarray], taus: Sequence[float] | np.ndarray, *,
                         reps: int = DEFAULT_REPS, seed: int = DEFAULT_SEED,
                         confidence: float = CONFIDENCE) -> dict[str, Profile]:
    """Run-score distributions (fraction of runs with score > tau) with bootstrap bands.

    Args:
        scores: ``{method: per-run scores}``.
        taus: thresholds (e.g. ``np.linspace(0, 1, 101)`` for success rates).
        reps: bootstrap replications.
        seed: seeds the bootstrap (one draw for all methods, in the mapping's order).
        confidence: the bands' coverage.

    Returns:
        ``{method: Profile}`` from ``rliable.library.create_performance_profile``.

    Raises:
        StatsInputError: no methods, no thresholds, or a method without finite scores.
    """
    _check(reps, confidence)
    if not scores:
        raise StatsInputError("performance_profiles: no methods given; pass {method: per-run scores}")
    t = np.asarray(taus, dtype=float).reshape(-1)
    if t.size == 0 or not np.all(np.isfinite(t)):
        raise StatsInputError(f"performance_profiles: thresholds must be finite and non-empty, got {t.tolist()}")
    data = {k: _runs(v, f"performance_profiles ({k})") for k, v in scores.items()}
    library, _ = _rliable()

    def distribution(s: np.ndarray, tau: np.ndarray) -> np.ndarray:  # rliable's run-score distribution, vectorised
        return np.asarray((s.reshape(-1)[:, None] > tau[None, :]).mean(axis=0))

    with _seeded(seed):
        prof, ci = library.create_performance_profile(data, t, custom_profile_func=distribution, reps=reps,
                                                      confidence_interval_size=confidence)
    return {k: Profile(t.tolist(), np.asarray(prof[k]).tolist(), np.asarray(ci[k])[0].tolist(),
                       np.asarray(ci[k])[1].tolist(), int(data[k].shape[0])) for k in data}


def mean_curve_interval(curves: np.ndarray, *, reps: int = DEFAULT_REPS, seed: int = DEFAULT_SEED,
                        confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over runs of learning curves at each step, with a stratified bootstrap band over runs.

    Args:
        curves: ``(runs, steps)`` success rates on the steps all runs share.
        reps: bootstrap replications.
        seed: seeds the bootstrap.
        confidence: the band's coverage.

    Returns:
        ``(mean, low, high)``, each of shape ``(steps,)``; one run gives a zero-width band.

    Raises:
        StatsInputError: not a non-empty 2-D array of finite values.
    """
    _check(reps, confidence)
    c = np.asarray(curves, dtype=float)
    if c.ndim != 2 or c.size == 0 or not np.all(np.isfinite(c)):
        raise StatsInputError(f"mean_curve_interval: expected a non-empty (runs, steps) array of finite success rates, "
                              f"got shape {c.shape}")
    library, _ = _rliable()
    mean_over_runs: Callable[[np.ndarray], np.ndarray] = lambda s: s.mean(axis=0)
    with _seeded(seed):
        _, ci = library.get_interval_estimates({"c": c}, mean_over_runs, reps=reps, confidence_interval_size=confidence)
    band = np.asarray(ci["c"])
    return c.mean(axis=0), band[0], band[1]


def fmt_interval(iv: Interval | None, scale: float = 100.0, digits: int = 1) -> str:
    """``"97.3 [95.0, 99.0]"`` (scaled, e.g. to percent), ``"-"`` for None."""
    if iv is None or math.isnan(iv.point):
        return "-"
    return f"{scale * iv.point:.{digits}f} [{scale * iv.low:.{digits}f}, {scale * iv.high:.{digits}f}]"
