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
    PrecondError,
    RuleSyntaxError,
    UnknownEnvError,
    UnknownNameError,
)
from precondrl.core.rules import parse_rule
from precondrl.core.trace import JsonlTracer, MemoryTracer, TraceEvent
from precondrl.experiments.check_bn import check_bn
from precondrl.placements.gate import Decision, Gate
from precondrl.placements.wrappers import Enforcer, Observer, PreconditionFeatures, Verifier, verifier_masks

__version__ = "0.1.0"

__all__ = [
    "ActionSpaceMismatchError",
    "BNValidationError",
    "CheckpointError",
    "CycleError",
    "Decision",
    "EmptyMaskError",
    "Enforcer",
    "Evaluation",
    "Explanation",
    "Gate",
    "InvalidActionError",
    "JsonlTracer",
    "MemoryTracer",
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
    "verifier_masks",
    "__version__",
    "audit_path",
    "audit_trace",
    "check_bn",
    "parse_rule",
]

