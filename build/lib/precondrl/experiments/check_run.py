"""The runs behind :func:`check_bn`: the env under the Observer and under SE, each step judged.

See :mod:`precondrl.experiments.check_bn` for what is measured (ran with the rule true / false,
sound, complete, the env's own mask, dead) and how episodes and policies are seeded.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from precondrl.core.bn import Evaluation, PreconditionBN
from precondrl.core.errors import ActionSpaceMismatchError, BNValidationError, PrecondError
from precondrl.core.rules import Rule
from precondrl.core.trace import MemoryTracer
from precondrl.experiments.check_report import ActionReport, CheckReport, CounterExample, RunSummary
from precondrl.placements.compound import CompoundEnforcer, CompoundObserver, SlotSpec
from precondrl.placements.wrappers import MASK_KEY, Enforcer, Observer

__all__ = ["CheckBNError", "Policy", "RandomPolicy", "check_bn"]


class CheckBNError(PrecondError, ValueError):
    """check_bn was asked for something it cannot run (bad episode count, unknown domain option, ...)."""


class Policy(Protocol):
    """``policy(obs, env) -> action`` on the wrapped env (Observer: env actions; SE: navigation).

    ``env`` is the placement wrapper, so a policy may read ``env.get_wrapper_attr("evaluation")``
    or ``env.unwrapped``. An optional ``reset(seed)`` method is called before every episode.
    """

    def __call__(self, obs: Any, env: gym.Env[Any, Any]) -> Any:
        """The action to take on ``obs``."""
        ...


class RandomPolicy:
    """Uniform random actions from the wrapped env's action space (Discrete or bounded Box), seeded per episode.

    Example:
        >>> pol = RandomPolicy(); pol.reset(0)
        >>> env = gym.make("CartPole-v1")
        >>> pol(None, env) in (0, 1)
        True
    """

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        """Seed the next episode's draws."""
        self._rng = np.random.default_rng(seed)

    def __call__(self, obs: Any, env: gym.Env[Any, Any]) -> Any:
        """A uniform draw from ``env.action_space`` (``obs`` is not read).

        Raises:
            ActionSpaceMismatchError: the space is neither Discrete nor a bounded Box.
        """
        space = env.action_space
        if isinstance(space, gym.spaces.Discrete):
            return int(space.start) + int(self._rng.integers(int(space.n)))
        if isinstance(space, gym.spaces.Box) and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)):
            return self._rng.uniform(space.low, space.high).astype(space.dtype)
        raise ActionSpaceMismatchError(f"RandomPolicy samples Discrete or bounded Box spaces, got {space}; "
                                       "pass policy= a policy for this env")



def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if x is None or isinstance(x, bool | int | float | str):
        return x
    return repr(x)


class _OwnMask(gym.Wrapper[Any, Any, Any, Any]):
    """Keeps a copy of the inner env's own ``info["action_mask"]`` (the Observer above overwrites the key)."""

    def __init__(self, env: gym.Env[Any, Any], n_actions: int) -> None:
        super().__init__(env)
        self.n_actions = n_actions
        self.mask: np.ndarray | None = None

    def _keep(self, info: dict[str, Any]) -> None:
        m = info.get(MASK_KEY)
        if m is None:
            self.mask = None
            return
        mask = np.array(m, dtype=bool).reshape(-1)
        if mask.shape != (self.n_actions,):
            raise ActionSpaceMismatchError(f"the env's info[{MASK_KEY!r}] has shape {np.shape(m)}, but the BN declares "
                                           f"n_actions={self.n_actions}; publish one bool per env action (or none)")
        self.mask = mask

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._keep(info)
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._keep(info)
        return obs, reward, terminated, truncated, info


@dataclass
class _Tally:
    ran_rule_true: int = 0
    ran_rule_false: int = 0
    effect_followed: int = 0
    effect_appeared: int = 0
    unsound: int = 0
    incomplete: int = 0
    inconclusive: int = 0
    first_unsound: CounterExample | None = None
    first_incomplete: CounterExample | None = None
    mask_steps: int = 0
    mask_unsound: int = 0
    mask_incomplete: int = 0
    first_mask_unsound: CounterExample | None = None
    first_mask_incomplete: CounterExample | None = None
    se_rule_held: int = 0
    se_candidate: int = 0
    se_served_held: int = 0
    se_earlier: int = 0
    se_fired: int = 0


@dataclass
class _Firing:
    """A sample being judged: an action that ran (a compound firing may span several steps)."""

    rule: bool
    before: bool
    ev: Evaluation
    obs: Any
    step: int
    steps: int = 0
    seen: bool = False
    after: dict[str, bool] = field(default_factory=dict)


def _policy_seed(seed: int, run: int, episode: int) -> int:
    return int(np.random.SeedSequence([seed, run, episode]).generate_state(1)[0])


def _reset_policy(policy: Any, seed: int) -> None:
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset(seed)


def _solved(info: dict[str, Any], reward: Any, terminated: bool) -> bool:
    if "is_success" in info:
        return bool(info["is_success"])
    return bool(terminated and float(reward) > 0)


class _Checker:
    def __init__(self, make_env: Callable[[], gym.Env[Any, Any]], bn: PreconditionBN, slot: SlotSpec | None,
                 episodes: int, seed: int, window: int) -> None:
        self.make_env, self.bn, self.slot = make_env, bn, slot
        self.episodes, self.seed, self.window = episodes, seed, window
        self.tallies = [_Tally() for _ in bn.structural]
        self.effects: tuple[Rule | None, ...] = bn.effect_rules
        self.serves = tuple(None if sa.serves is None else bn.subgoal_names.index(sa.serves) for sa in bn.structural)
        self.slot_i = None if slot is None else [sa.name for sa in bn.structural].index(slot.structural)
        self.runs: list[RunSummary] = []
        self.env_mask = False

    # -- helpers
    def _effect(self, i: int, values: dict[str, bool]) -> bool:
        rule = self.effects[i]
        return False if rule is None else rule.evaluate(values)

    def _example(self, run: str, k: int, f: _Firing, i: int, note: str) -> CounterExample:
        sa = self.bn.structural[i]
        text = str(self.bn.explain(sa.action, f.ev)) + f"\n{note}"
        return CounterExample(run=run, episode=k, seed=self.seed + k, step=f.step, explanation=text,
                              values_before=f.ev.values(), values_after=dict(f.after), observation=_jsonable(f.obs))

    def _judge(self, run: str, k: int, i: int, f: _Firing, final: bool) -> bool:
        """Judge ``f`` if it is decided (effect seen, window over, or ``final``); return whether it was."""
        if not (f.seen or f.steps >= self.window or final):
            return False
        t, eff = self.tallies[i], self.effects[i]
        if f.rule:
            t.ran_rule_true += 1
            if f.seen:
                t.effect_followed += 1
            elif eff is not None and f.steps >= self.window:
                t.unsound += 1
                if t.first_unsound is None:
                    span = "right after the step" if self.window == 1 else f"in the {f.steps} steps of the firing"
                    t.first_unsound = self._example(run, k, f, i, f"  its rule held, but its effect {str(eff)!r} did not "
                                                                  f"hold {span}")
            elif eff is not None:
                t.inconclusive += 1
        else:
            t.ran_rule_false += 1
            if f.seen and not f.before:
                t.effect_appeared += 1
                t.incomplete += 1
                if t.first_incomplete is None:
                    t.first_incomplete = self._example(run, k, f, i, f"  its rule was false, yet it ran and its effect "
                                                                     f"{str(eff)!r} went from false to true")
        return True

    def _mask_check(self, run: str, k: int, step: int, mask: np.ndarray, ev: Evaluation, obs: Any) -> None:
        bn = self.bn
        for i, sa in enumerate(bn.structural):
            t = self.tallies[i]
            t.mask_steps += 1
            env_ok = bool(mask[sa.action])
            any_rule = any(bool(ev.legal[j]) for j, other in enumerate(bn.structural) if other.action == sa.action)
            f = _Firing(rule=bool(ev.legal[i]), before=False, ev=ev, obs=obs, step=step)
            if ev.legal[i] and not env_ok:
                t.mask_unsound += 1
                if t.first_mask_unsound is None:
                    t.first_mask_unsound = self._example(run, k, f, i, f"  its rule held, but the env's own action_mask "
                                                                       f"forbids env action {sa.action}")
            elif env_ok and not any_rule:
                t.mask_incomplete += 1
                if t.first_mask_incomplete is None:
                    t.first_mask_incomplete = self._example(run, k, f, i, f"  the env's own action_mask allows env action "
                                                                          f"{sa.action}, but no rule for it holds")

    # -- the runs
    def observe(self, name: str, policy: Any) -> None:
        run_id = len(self.runs)
        bn, slot = self.bn, self.slot
        raw = self.make_env()
        own = None
        env: gym.Env[Any, Any]
        if slot is None and isinstance(raw.action_space, gym.spaces.Box):
            raw.close()
            raise ActionSpaceMismatchError(f"the env's actions are {raw.action_space}, a compound action: pass "
                                           "slot=SlotSpec(...) naming the entry the structural action drives")
        if slot is None:
            own = _OwnMask(raw, bn.n_actions)
            env = Observer(own, bn)
        else:
            env = CompoundObserver(raw, bn, slot)
        wrapper: Any = env
        steps = solved = 0
        try:
            for k in range(self.episodes):
                _reset_policy(policy, _policy_seed(self.seed, run_id, k))
                obs, info = env.reset(seed=self.seed + k)
                open_: dict[int, _Firing] = {}  # compound: the firing being judged
                firing = False
                done, t = False, 0
                while not done:
                    ev: Evaluation = wrapper.evaluation
                    if own is not None and own.mask is not None:
                        self.env_mask = True
                        self._mask_check(name, k, t, own.mask, ev, obs)
                    action = policy(obs, env)
                    nxt, reward, terminated, truncated, info = env.step(action)
                    done = bool(terminated or truncated)
                    after = wrapper.evaluation.values()
                    if slot is None:
                        ran = bn.check_action(action)
                        for i, sa in enumerate(bn.structural):
                            if sa.action == ran:
                                f = _Firing(rule=bool(ev.legal[i]), before=self._effect(i, ev.values()), ev=ev, obs=obs,
                                            step=t, steps=1, seen=self._effect(i, after), after=after)
                                self._judge(name, k, i, f, final=True)
                    else:
                        assert self.slot_i is not None
                        i = self.slot_i
                        executed = np.asarray(info["precond"]["executed_action"], dtype=float)
                        fires = slot.fires(float(executed[slot.index]))
                        if fires and not firing:
                            open_[i] = _Firing(rule=bool(ev.legal[i]), before=self._effect(i, ev.values()), ev=ev,
                                               obs=obs, step=t)
                        if not fires and i in open_:  # the firing stopped before it was decided
                            self._judge(name, k, i, open_.pop(i), final=True)
                        if fires and i in open_:
                            f = open_[i]
                            f.steps += 1
                            f.after = after
                            f.seen = f.seen or self._effect(i, after)
                            if self._judge(name, k, i, f, final=False):
                                del open_[i]
                        firing = fires
                    obs, t = nxt, t + 1
                for i, f in open_.items():  # the episode ended inside a firing
                    self._judge(name, k, i, f, final=True)
                steps += t
                solved += _solved(info, reward, bool(terminated))
        finally:
            env.close()
        self.runs.append(RunSummary(name, "observe", self.episodes, steps, solved))

    def enforce(self, name: str, policy: Any) -> None:
        run_id = len(self.runs)
        bn = self.bn
        tracer = MemoryTracer()
        env: gym.Env[Any, Any] = (Enforcer(self.make_env(), bn, tracer=tracer) if self.slot is None
                                  else CompoundEnforcer(self.make_env(), bn, self.slot, tracer=tracer))
        wrapper: Any = env
        steps = solved = 0
        try:
            for k in range(self.episodes):
                _reset_policy(policy, _policy_seed(self.seed, run_id, k))
                obs, info = env.reset(seed=self.seed + k)
                done, t = False, 0
                while not done:
                    ev: Evaluation = wrapper.evaluation
                    for i in np.flatnonzero(ev.legal):
                        tl, served = self.tallies[i], self.serves[i]
                        tl.se_rule_held += 1
                        if served is None or served == ev.active_subgoal:
                            tl.se_candidate += 1
                        elif ev.subgoals[served]:
                            tl.se_served_held += 1
                        elif ev.active_subgoal < served:
                            tl.se_earlier += 1
                    obs, reward, terminated, truncated, info = env.step(policy(obs, env))
                    done, t = bool(terminated or truncated), t + 1
                steps += t
                solved += _solved(info, reward, bool(terminated))
        finally:
            env.close()
        names = [sa.name for sa in bn.structural]
        for e in tracer.events:
            if e.kind in ("fired", "autofired"):
                for n in e.structural:
                    self.tallies[names.index(n)].se_fired += 1
        self.runs.append(RunSummary(name, "se", self.episodes, steps, solved))

    def report(self, env_label: str | None) -> CheckReport:
        bn = self.bn
        out = []
        for i, (sa, t) in enumerate(zip(bn.structural, self.tallies, strict=True)):
            eff = self.effects[i]
            has_effect = eff is not None
            sound: bool | None = None
            if (has_effect and t.ran_rule_true) or t.mask_steps:
                sound = t.unsound == 0 and t.mask_unsound == 0
            complete: bool | None = None
            if (has_effect and t.ran_rule_false) or t.mask_steps:
                complete = t.incomplete == 0 and t.mask_incomplete == 0
            dead = t.se_rule_held > 0 and t.se_fired == 0
            reason = None
            if dead:
                parts = [f"its rule held on {t.se_rule_held} step(s) under SE, which never fired it"]
                if t.se_served_held:
                    parts.append(f"on {t.se_served_held} of them its served subgoal {sa.serves!r} already held, so g* had "
                                 f"moved past it and the gate never offered the action: a subgoal that holds whenever "
                                 f"the rule does (written as the action's precondition) hides the action from SE; "
                                 f"make {sa.serves!r} what the action achieves"
                                 + (f" (e.g. its effect {str(eff)!r})" if eff is not None else ""))
                if t.se_earlier:
                    parts.append(f"on {t.se_earlier} g* was an earlier subgoal than {sa.serves!r}")
                if t.se_candidate:
                    parts.append(f"on {t.se_candidate} it was a candidate but another legal action consistent with g* "
                                 "was fired first (SE fires the first in declaration order)")
                reason = "; ".join(parts)
            out.append(ActionReport(
                name=sa.name, action=int(sa.action), rule=str(bn.rules[i]), effect=None if eff is None else str(eff),
                serves=sa.serves, ran_rule_true=t.ran_rule_true, ran_rule_false=t.ran_rule_false,
                effect_followed=t.effect_followed, effect_appeared=t.effect_appeared, unsound=t.unsound,
                incomplete=t.incomplete, inconclusive=t.inconclusive, first_unsound=t.first_unsound,
                first_incomplete=t.first_incomplete, mask_steps=t.mask_steps, mask_unsound=t.mask_unsound,
                mask_incomplete=t.mask_incomplete, first_mask_unsound=t.first_mask_unsound,
                first_mask_incomplete=t.first_mask_incomplete, se_rule_held=t.se_rule_held, se_candidate=t.se_candidate,
                se_served_held=t.se_served_held, se_fired=t.se_fired, sound=sound, complete=complete, dead=dead,
                dead_reason=reason))
        return CheckReport(bn=bn.name, env=env_label, episodes=self.episodes, seed=self.seed,
                           effect_window=self.window, env_mask=self.env_mask, runs=tuple(self.runs), actions=tuple(out))


def check_bn(make_env: Callable[[], gym.Env[Any, Any]], bn: PreconditionBN, *, episodes: int = 20,
             policy: Policy | None = None, seed: int = 0, scripted: Policy | None = None,
             scripted_nav: Policy | None = None, slot: SlotSpec | None = None, effect_window: int | None = None,
             env_label: str | None = None) -> CheckReport:
    """Run the real env and test every structural action's rule (see the module docstring).

    Runs, each of ``episodes`` episodes with reset seeds ``seed .. seed + episodes - 1``:
    under the Observer ``policy`` (default :class:`RandomPolicy`) and ``scripted`` if given; under
    SE random navigation and ``scripted_nav`` if given.

    Args:
        make_env: builds a fresh, unwrapped env with ``Discrete(bn.n_actions)`` actions (or, with
            ``slot``, the compound Box action), called once per run.
        bn: the BN to check. Actions without an ``effect`` are counted but not judged (unless the
            env publishes ``info["action_mask"]``).
        episodes: episodes per run.
        policy: ``policy(obs, env) -> env action`` under the Observer, in place of the random policy.
        seed: the first reset seed; the same seed gives the same report.
        scripted: a domain's scripted policy (env actions, structural ones included), run under the
            Observer besides ``policy``.
        scripted_nav: a scripted navigation policy (SE navigation indices, or the motion of a
            compound action), run under SE besides random navigation.
        slot: for a compound action space, the slot that the structural action drives.
        effect_window: steps within which a compound firing's effect must follow (default the
            slot's ``window``, at least 1); discrete actions always use 1.
        env_label: a name for the env in the report (e.g. the ENV id).

    Returns:
        The :class:`CheckReport`; ``report.ok`` is False on an unsound rule or a dead action.

    Raises:
        CheckBNError: ``episodes`` or ``effect_window`` is not a positive int.
        ActionSpaceMismatchError: the env's action space does not fit the BN (or the slot).
        BNValidationError: ``slot`` names no structural action of ``bn``.

    Example:
        >>> from toys import KeyDoorLine, key_door_bn  # doctest: +SKIP
        >>> check_bn(KeyDoorLine, key_door_bn(), episodes=10).ok  # doctest: +SKIP
        True
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise CheckBNError(f"episodes must be a positive int, got {episodes!r}")
    if slot is not None and slot.structural not in [sa.name for sa in bn.structural]:
        raise BNValidationError(f"slot drives {slot.structural!r}, which is not a structural action of BN {bn.name!r} "
                                f"({', '.join(sa.name for sa in bn.structural)})")
    if slot is None:
        window = 1
        if effect_window not in (None, 1):
            raise CheckBNError(f"effect_window={effect_window!r} applies to compound (slot) actions only; a discrete "
                               "action's effect must hold right after its step: leave it None")
    else:
        window = max(1, slot.window) if effect_window is None else effect_window
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise CheckBNError(f"effect_window must be a positive int, got {effect_window!r}")
    checker = _Checker(make_env, bn, slot, episodes, seed, window)
    checker.observe("random" if policy is None else "policy", RandomPolicy() if policy is None else policy)
    if scripted is not None:
        checker.observe("scripted", scripted)
    checker.enforce("random navigation", RandomPolicy())
    if scripted_nav is not None:
        checker.enforce("scripted navigation", scripted_nav)
    return checker.report(env_label)
