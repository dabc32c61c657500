"""precondrl: action-precondition Bayesian networks for RL agents (SV, SE, SL placements)."""

from precondrl.core.bn import (
    Evaluation,
    Explanation,
    Predicate,
    PreconditionBN,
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
from precondrl.placements.gate import Decision, Gate
from precondrl.placements.wrappers import Enforcer, Observer, PreconditionFeatures, Verifier

__version__ = "0.1.0"

__all__ = [
    "PreconditionBN", "State", "Predicate", "Subgoal", "StructuralAction", "Evaluation", "Explanation",
    "SubgoalTracker", "parse_rule", "Gate", "Decision", "Observer", "Verifier", "Enforcer",
    "PreconditionFeatures", "TraceEvent", "JsonlTracer", "MemoryTracer", "PrecondError", "BNValidationError",
    "RuleSyntaxError", "UnknownNameError", "CycleError", "ActionSpaceMismatchError", "InvalidActionError",
    "EmptyMaskError", "UnknownEnvError", "CheckpointError", "__version__",
]
