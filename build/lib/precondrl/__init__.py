"""precondrl: action-precondition Bayesian networks for RL agents (SV, SE, SL placements)."""

from precondrl.core.audit import audit_path, audit_trace
from precondrl.core.bn import (
    Evaluation,
    Explanation,
    PreconditionBN,
    Predicate,
    State,
    StructuralAction,
    Subgoal,
    SubgoalTracker,
)
from precondrl.core.errors import (
    ActionSpaceMismatchError,
    BNValidationError,
    CheckpointError,
    CycleError,
    EmptyMaskError,
    InvalidActionError,
    ObservationError,
    PrecondError,
    RuleSyntaxError,
    UnknownEnvError,
    UnknownNameError,
)
from precondrl.core.memo import EvalCache
from precondrl.core.noisy import NoisyBN
from precondrl.core.rules import parse_rule
from precondrl.core.trace import JsonlTracer, MemoryTracer, TraceEvent
from precondrl.experiments.check_bn import check_bn
from precondrl.placements.gate import Decision, Gate
from precondrl.placements.vector import MaskedVectorEnv
from precondrl.placements.wrappers import Enforcer, Observer, PreconditionFeatures, Verifier, policy_fallback, verifier_masks

__version__ = "0.1.0"

__all__ = [
    "ActionSpaceMismatchError",
    "BNValidationError",
    "CheckpointError",
    "CycleError",
    "Decision",
    "EmptyMaskError",
    "Enforcer",
    "EvalCache",
    "Evaluation",
    "Explanation",
    "Gate",
    "InvalidActionError",
    "JsonlTracer",
    "MaskedVectorEnv",
    "MemoryTracer",
    "NoisyBN",
    "ObservationError",
    "Observer",
    "PrecondError",
    "PreconditionBN",
    "PreconditionFeatures",
    "Predicate",
    "RuleSyntaxError",
    "State",
    "StructuralAction",
    "Subgoal",
    "SubgoalTracker",
    "TraceEvent",
    "UnknownEnvError",
    "UnknownNameError",
    "Verifier",
    "policy_fallback",
    "verifier_masks",
    "__version__",
    "audit_path",
    "audit_trace",
    "check_bn",
    "parse_rule",
]

