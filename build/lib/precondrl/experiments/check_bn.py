"""``precondrl check-bn``: run the real env and test each structural action's rule against what it did.

A precondition BN says when a structural action may fire (its rule rho_a); a declared effect
(``StructuralAction(..., effect="...")``, an expression over predicates and subgoals) says what
should hold right after it ran. :func:`check_bn` runs the env under an
:class:`~precondrl.placements.wrappers.Observer` (nothing gated, so the policy's structural actions
run whatever the rule says) and under an :class:`~precondrl.placements.wrappers.Enforcer` (SE), and
reports per structural action:

* **ran** with its rule true / false: the steps at which its env action ran, split by rho_a
  evaluated on the observation the action was taken on (several structural actions may share one
  env action, e.g. ``pickup_key`` and ``pickup_ball``: each of them counts the step);
* **sound** (rule true -> effect): a violation is a step at which the action ran with its rule
  true and its effect was false right after the step;
* **complete** (rule false -> no effect): a violation is a step at which it ran with its rule false,
  its effect false before the step and true after it (the action did what the rule says it cannot);
* **env mask**, where the env publishes its own legality (``info["action_mask"]``, one bool per
  env action, read below the Observer, which overwrites that key): on every step, rule true while
  the env's mask forbids the action is a sound violation; the env's mask allowing the action
  while no rule of that env action holds is a complete violation;
* **dead**: under SE with random navigation (and the domain's scripted navigation, if given) the
  rule held on at least one step but SE never fired the action. SE fires only actions whose
  ``serves`` subgoal is g*, the first unmet subgoal, so a subgoal that holds whenever the rule does
  (a subgoal written as the action's own precondition) hides the action from SE for good; the
  report says on how many of those steps the served subgoal already held.

``sound``/``complete`` are None ("untested") where the action has no effect and the env no mask,
or where it never ran with its rule true (false). Each counter-example keeps the first violation's
observation, the predicate values before and after, and :meth:`PreconditionBN.explain`'s
explanation. Episode ``k`` of every run resets the env with seed ``seed + k``; the random policy's
draws are seeded from ``(seed, run, k)``, so the same seed gives the same report.

Compound actions (Fetch's gripper slot, :class:`~precondrl.placements.compound.SlotSpec`): the
structural action ran on the steps its slot was at the fire value, and a run of consecutive
firing steps is one firing (as the trace counts it). Its rule is read where the firing starts and
its effect is looked for in the first ``effect_window`` steps of the firing (default: the slot's
``window``, the steps the fingers are given to close): no effect in a firing that lasted the whole
window is unsound; a firing stopped earlier without it is inconclusive (counted, not a violation).
For discrete actions ``effect_window`` is 1: the effect must hold right after the step.

The runs are in :mod:`precondrl.experiments.check_run`, the report types in
:mod:`precondrl.experiments.check_report`; this module holds the registered domains' set-ups
(:func:`domain_check`, :func:`check_domain`) and re-exports the rest.

Example:
    >>> from precondrl.domains.obstructed_maze import ScriptedSolver, make_bn, make_env  # doctest: +SKIP
    >>> report = check_bn(lambda: make_env("raw"), make_bn(), episodes=5, seed=0,
    ...                   scripted=ScriptedSolver(), scripted_nav=ScriptedSolver(navigation_only=True))  # doctest: +SKIP
    >>> report.ok, report.incomplete                              # doctest: +SKIP
    (True, ('drop_key',))
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from precondrl.core.bn import PreconditionBN
from precondrl.experiments.check_report import ActionReport, CheckReport, CounterExample, RunSummary
from precondrl.experiments.check_run import CheckBNError, Policy, RandomPolicy, check_bn
from precondrl.placements.compound import SlotSpec

__all__ = ["ActionReport", "CheckBNError", "CheckReport", "CounterExample", "DomainCheck", "Policy", "RandomPolicy",
           "RunSummary", "check_bn", "check_domain", "domain_check"]


@dataclass(frozen=True)
class DomainCheck:
    """What ``precondrl check-bn ENV`` runs for one registered domain."""

    make_env: Callable[[], gym.Env[Any, Any]]
    bn: PreconditionBN
    slot: SlotSpec | None = None
    scripted: Policy | None = None
    scripted_nav: Policy | None = None


class _TaxiScripted:
    """Dijkstra's next hop (``ShortestPathPolicy``) as a check_bn policy; built on the env's network at first use."""

    def __init__(self, navigation_only: bool) -> None:
        self.navigation_only = navigation_only
        self._policy: Any = None

    def reset(self, seed: int) -> None:
        """Start an episode (the policy is deterministic; ``seed`` is accepted for the policy protocol)."""
        if self._policy is not None:
            self._policy.reset()

    def __call__(self, obs: Any, env: gym.Env[Any, Any]) -> int:
        """The next hop's move slot (with a legal pickup/dropoff first unless ``navigation_only``)."""
        if self._policy is None:
            from precondrl.domains.astoria.baselines import ShortestPathPolicy

            u: Any = env.unwrapped
            self._policy = ShortestPathPolicy(u.network, structural=not self.navigation_only, n_move_slots=u.n_move_slots)
        return int(self._policy(obs))


def _options(env_id: str, options: Mapping[str, Any] | None, allowed: tuple[str, ...]) -> dict[str, Any]:
    opts = dict(options or {})
    bad = sorted(set(opts) - set(allowed))
    if bad:
        raise CheckBNError(f"check-bn {env_id}: unknown --env-set option(s) {bad}; this domain takes "
                           f"{', '.join(allowed) or 'none'}")
    return opts


def domain_check(env_id: str, options: Mapping[str, Any] | None = None) -> DomainCheck:
    """The env factory, BN, slot and scripted policies ``precondrl check-bn`` uses for a registered ENV id.

    Options (``--env-set KEY=VALUE``): ``minigrid-om-1dlh``: ``max_steps``, ``drop_rule``,
    ``drop_autofire``; ``fetch-pick-place``: any :class:`~precondrl.domains.fetch.FetchThresholds`
    field; ``astoria-taxi``: ``graph`` (default ``"astoria"``; ``"astoria-zone7"`` is the small one)
    and ``horizon``.

    Raises:
        UnknownEnvError: the id is not registered.
        CheckBNError: an unknown option.
    """
    from precondrl.experiments.registry import get_domain

    get_domain(env_id)  # a clear error for an unknown id
    if env_id == "minigrid-om-1dlh":
        from precondrl.domains import obstructed_maze as om

        opts = _options(env_id, options, ("max_steps", "drop_rule", "drop_autofire"))
        max_steps = int(opts.pop("max_steps", om.DEFAULT_MAX_STEPS))
        bn = om.make_bn(**opts)
        return DomainCheck(lambda: om.make_env("raw", max_steps=max_steps), bn, scripted=om.ScriptedSolver(),
                           scripted_nav=om.ScriptedSolver(navigation_only=True))
    if env_id == "fetch-pick-place":
        from precondrl.domains import fetch

        opts = _options(env_id, options, tuple(fetch.FetchThresholds.__dataclass_fields__))
        th = fetch.FetchThresholds(**opts)
        return DomainCheck(lambda: fetch.make_env("raw"), fetch.make_bn(th), slot=fetch.make_slot(th),
                           scripted=fetch.ScriptedPickPlace(), scripted_nav=fetch.ScriptedPickPlace(navigation_only=True))
    if env_id == "astoria-taxi":
        from precondrl.domains.astoria import TaxiRoutingEnv, load_network
        from precondrl.domains.astoria import make_bn as taxi_bn

        opts = _options(env_id, options, ("graph", "horizon"))
        net = load_network(opts.get("graph", "astoria"))
        horizon = int(opts.get("horizon", 200))

        def make() -> gym.Env[Any, Any]:
            return TaxiRoutingEnv(net, horizon=horizon)

        return DomainCheck(make, taxi_bn(net), scripted=_TaxiScripted(False), scripted_nav=_TaxiScripted(True))
    raise CheckBNError(f"check-bn has no set-up for {env_id!r} yet; call precondrl.check_bn(make_env, bn) directly")


def check_domain(env_id: str, *, episodes: int = 50, seed: int = 0,
                 options: Mapping[str, Any] | None = None) -> CheckReport:
    """:func:`check_bn` on a registered domain, with its scripted policies (what ``precondrl check-bn ENV`` runs).

    Example:
        >>> report = check_domain("astoria-taxi", episodes=5, options={"graph": "astoria-zone7"})  # doctest: +SKIP
        >>> report.ok, [a.name for a in report.actions]  # doctest: +SKIP
        (True, ['pickup', 'dropoff'])
    """
    d = domain_check(env_id, options)
    return check_bn(d.make_env, d.bn, episodes=episodes, seed=seed, scripted=d.scripted, scripted_nav=d.scripted_nav,
                    slot=d.slot, env_label=env_id)
