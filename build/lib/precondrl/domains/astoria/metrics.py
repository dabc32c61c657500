"""Routing metrics of the paper's Figure 4b: success, Dijkstra match, path ratio, SPL.

Pure functions over per-episode arrays: ``successes`` (bool), ``lengths`` (the agent's route length
in metres) and ``shortest`` (the Dijkstra length of the same trip, metres, > 0).

* success rate: mean of ``successes``;
* Dijkstra match: share of *successful* episodes whose length equals the shortest length within
  ``rtol``/``atol`` (an optimal route, possibly a different one of equal length);
* path ratio: ``length / shortest`` over *successful* episodes (mean, or median);
* SPL (Anderson et al. 2018): ``mean_i S_i * l_i / max(p_i, l_i)`` over *all* episodes, with
  ``l_i`` the shortest and ``p_i`` the agent's length.

Metrics over no successful episode are ``nan``.

Example:
    >>> summarize([True, True, False], [100.0, 150.0, 90.0], [100.0, 100.0, 80.0]).spl
    0.5555555555555555
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from precondrl.core.errors import PrecondError

__all__ = [
    "MetricsError",
    "RoutingMetrics",
    "dijkstra_match",
    "path_ratio",
    "path_ratios",
    "route_lengths",
    "spl",
    "success_rate",
    "summarize",
]


class MetricsError(PrecondError, ValueError):
    """Metric inputs are malformed (the message names the bad value and the fix)."""


def _arrays(successes: Iterable[Any], lengths: Iterable[float], shortest: Iterable[float]) -> tuple[np.ndarray, ...]:
    s = np.asarray(list(successes), dtype=bool)
    p = np.asarray(list(lengths), dtype=np.float64)
    ell = np.asarray(list(shortest), dtype=np.float64)
    if not (s.shape == p.shape == ell.shape) or s.ndim != 1:
        raise MetricsError(
            f"successes, lengths and shortest must be 1-d and of equal length, got {s.shape}, {p.shape}, {ell.shape}"
        )
    if s.size == 0:
        raise MetricsError("no episodes given; pass at least one episode")
    bad = np.flatnonzero(~np.isfinite(ell) | (ell <= 0.0))
    if bad.size:
        raise MetricsError(
            f"shortest length of episode {int(bad[0])} is {ell[bad[0]]!r}; it must be a positive finite number of metres "
            "(drop trips whose source equals their goal)"
        )
    bad = np.flatnonzero(s & (~np.isfinite(p) | (p < 0.0)))
    if bad.size:
        raise MetricsError(f"route length of successful episode {int(bad[0])} is {p[bad[0]]!r}; it must be >= 0")
    return s, p, ell


def success_rate(successes: Iterable[Any]) -> float:
    """Share of successful episodes."""
    s = np.asarray(list(successes), dtype=bool)
    if s.size == 0:
        raise MetricsError("no episodes given; pass at least one episode")
    return float(s.mean())


def path_ratios(successes: Iterable[Any], lengths: Iterable[float], shortest: Iterable[float]) -> np.ndarray:
    """``length / shortest`` of each successful episode."""
    s, p, ell = _arrays(successes, lengths, shortest)
    return p[s] / ell[s]


def path_ratio(
    successes: Iterable[Any], lengths: Iterable[float], shortest: Iterable[float], *, reduce: str = "mean"
) -> float:
    """Mean (or ``reduce="median"``) path ratio over successful episodes; ``nan`` if none."""
    if reduce not in ("mean", "median"):
        raise MetricsError(f"reduce must be 'mean' or 'median', got {reduce!r}")
    r = path_ratios(successes, lengths, shortest)
    if r.size == 0:
        return float("nan")
    return float(np.mean(r) if reduce == "mean" else np.median(r))


def dijkstra_match(
    successes: Iterable[Any],
    lengths: Iterable[float],
    shortest: Iterable[float],
    *,
    rtol: float = 1e-9,
    atol: float = 1e-6,
) -> float:
    """Share of successful episodes whose route is as short as Dijkstra's (``nan`` if none succeeded)."""
    s, p, ell = _arrays(successes, lengths, shortest)
    if not s.any():
        return float("nan")
    return float(np.mean(np.abs(p[s] - ell[s]) <= atol + rtol * ell[s]))


def spl(successes: Iterable[Any], lengths: Iterable[float], shortest: Iterable[float]) -> float:
    """Success weighted by path length: ``mean(S * l / max(p, l))`` over all episodes."""
    s, p, ell = _arrays(successes, lengths, shortest)
    p = np.where(s, p, 0.0)  # a failed episode contributes 0 whatever its length
    return float(np.mean(np.where(s, ell / np.maximum(p, ell), 0.0)))


@dataclass(frozen=True)
class RoutingMetrics:
    """The Figure-4b row: success, Dijkstra match, path ratio (mean and median), SPL, episode count."""

    n: int
    success: float
    dijkstra_match: float
    path_ratio: float
    path_ratio_median: float
    spl: float

    def as_dict(self) -> dict[str, float]:
        """The metrics as a plain dict (field name -> value), as the eval files store them."""
        return asdict(self)


def summarize(successes: Iterable[Any], lengths: Iterable[float], shortest: Iterable[float]) -> RoutingMetrics:
    """All metrics at once."""
    s, p, ell = _arrays(successes, lengths, shortest)
    return RoutingMetrics(
        n=int(s.size),
        success=success_rate(s),
        dijkstra_match=dijkstra_match(s, p, ell),
        path_ratio=path_ratio(s, p, ell),
        path_ratio_median=path_ratio(s, p, ell, reduce="median"),
        spl=spl(s, p, ell),
    )


def route_lengths(network: Any, routes: Sequence[Sequence[Hashable]]) -> np.ndarray:
    """Length in metres of each route (node-id sequences) on a :class:`StreetNetwork`.

    Raises:
        GraphError: a route uses a street that does not exist.
        UnknownNodeError: a route names a node that is not in the graph.
    """
    return np.array([network.route_length(r) for r in routes], dtype=np.float64)
