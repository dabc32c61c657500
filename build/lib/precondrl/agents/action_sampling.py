"""Drawing discrete actions within a legal set: masked logits and the coupled inverse-CDF draw."""

from __future__ import annotations

import numpy as np
import torch

from precondrl.core.errors import EmptyMaskError

__all__ = ["check_mask_rows", "coupled_sample", "masked_logits"]


def masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Set illegal logits to a large negative number; an all-false row raises :class:`EmptyMaskError`."""
    check_mask_rows(mask.numpy())
    return torch.where(mask, logits, torch.full_like(logits, -1e8))


def coupled_sample(probs: np.ndarray, u: np.ndarray, legal: np.ndarray | None = None,
                   fallback: np.ndarray | None = None) -> np.ndarray:
    """Draw one action per row of ``probs`` (N, A) from the uniforms ``u`` (N, 2), within ``legal``.

    The unrestricted inverse-CDF draw from ``u[:, 0]`` is kept wherever it is legal; only where it is
    not is the action drawn again, from ``u[:, 1]``, among the ``fallback`` actions (default: the
    legal ones). With the default that is exactly a draw from the masked (renormalised)
    distribution, and in every case it is the unmasked policy's own draw wherever the mask does not
    bind, so a masked and an unmasked run on the same uniforms part only at the steps the mask
    changed: SV against its baseline becomes a paired comparison.

    Example:
        >>> coupled_sample(np.array([[0.5, 0.5]]), np.array([[0.9, 0.2]]), np.array([[True, False]]))
        array([0])
    """
    first = _inverse_cdf(probs, u[:, 0])
    if legal is None:
        return first
    legal = np.asarray(legal, dtype=bool)
    redraw = legal if fallback is None else np.asarray(fallback, dtype=bool)
    check_mask_rows(redraw)
    kept = legal[np.arange(len(first)), first]
    return np.where(kept, first, _inverse_cdf(np.where(redraw, probs, 0.0), u[:, 1], redraw))


def check_mask_rows(mask: np.ndarray) -> None:
    """Raise :class:`EmptyMaskError` naming the first row of ``mask`` that allows no action."""
    empty = ~mask.any(axis=-1)
    if empty.any():
        raise EmptyMaskError(f"action mask row {int(np.flatnonzero(empty)[0])} allows no action; "
                             "a BN mask always allows navigation")


def _inverse_cdf(weights: np.ndarray, u: np.ndarray, support: np.ndarray | None = None) -> np.ndarray:
    c = np.cumsum(weights, axis=-1)
    idx = (c > u[:, None] * c[:, -1:]).argmax(-1)
    if support is not None:  # rows whose legal actions all have probability 0 (underflow): uniform over them
        dead = c[:, -1] <= 0
        if dead.any():
            idx[dead] = _inverse_cdf(support[dead].astype(float), u[dead])
    return idx
