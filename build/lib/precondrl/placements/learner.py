"""SL, the Symbolic Learner: a supervised head P_psi over phi(s), sigma(s) (torch, imported lazily).

P_psi outputs logits over ``[none, s_1, ..., s_K]`` (K structural actions of the BN). Its target
is what the BN's gate would fire in that state (:func:`sl_target`), ``none`` otherwise, so
navigation can win. On a single-action env the executed action is the argmax (or a sample) of
one joint distribution over ``A_nav + A_struct``::

    log p(nav i) = log pi(i) + log P(none),   log p(s_k) = log P(s_k)

i.e. one argmax over concat(nav logits, P_psi logits) once both are log-normalised. At inference
no mask is applied: SL can fire an illegal action, and the :class:`Observer` traces it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from precondrl.core.bn import Evaluation, PreconditionBN
from precondrl.placements.gate import Gate

if TYPE_CHECKING:
    import torch

__all__ = ["SLLabeler", "joint_logits", "joint_to_env_action", "make_p_head", "sl_target"]


class SLLabeler:
    """BN labels for P_psi: 0 = no structural action, k + 1 = structural action k.

    The label is the structural action the SE gate would fire in this state (its ``first``
    tie-break), so SL distils exactly the rule SE enforces.
    """

    def __init__(self, bn: PreconditionBN) -> None:
        self.bn = bn
        self._gate = Gate(bn, on_ambiguous="first")
        self._cache: dict[int, int] = {}

    def __call__(self, ev: Evaluation) -> int:
        """The label of ``ev`` (memoised per :attr:`Evaluation.key`)."""
        hit = self._cache.get(ev.key)
        if hit is None:
            cand = self._gate.candidates(ev)
            hit = self._cache[ev.key] = cand[0] + 1 if cand else 0
        return hit


def sl_target(bn: PreconditionBN, ev: Evaluation) -> int:
    """One BN label (see :class:`SLLabeler`, which memoises it)."""
    return SLLabeler(bn)(ev)


def make_p_head(in_dim: int, n_structural: int, hidden: int = 64) -> torch.nn.Module:
    """A small MLP P_psi: ``in_dim -> hidden -> hidden -> 1 + n_structural`` logits."""
    from torch import nn

    return nn.Sequential(
        nn.Linear(in_dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, 1 + n_structural)
    )


def joint_logits(nav_logits: torch.Tensor, p_logits: torch.Tensor) -> torch.Tensor:
    """Log-probabilities over ``A_nav + A_struct`` (shape ``(..., n_nav + K)``)."""
    import torch

    log_pi = torch.log_softmax(nav_logits, dim=-1)
    log_p = torch.log_softmax(p_logits, dim=-1)
    return torch.cat([log_pi + log_p[..., :1], log_p[..., 1:]], dim=-1)


def joint_to_env_action(bn: PreconditionBN, index: int) -> int:
    """Env action id of joint index ``index`` (nav first, then structural in declaration order)."""
    n_nav = len(bn.navigation)
    return bn.navigation[index] if index < n_nav else bn.structural[index - n_nav].action
