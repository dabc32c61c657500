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

Example:
    >>> from precondrl.domains.obstructed_maze import ScriptedSolver, make_bn, make_env  # doctest: +SKIP
    >>> report = check_bn(lambda: make_env("raw"), make_bn(), episodes=5, seed=0,
    ...                   scripted=ScriptedSolver(), scripted_nav=ScriptedSolver(navigation_only=True))  # doctest: +SKIP
    >>> report.ok, report.incomplete                              # doctest: +SKIP
    (True, ('drop_key',))
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from precondrl.core.bn import Evaluation, PreconditionBN
from precondrl.core.errors import ActionSpaceMismatchError, BNValidationError, PrecondError
from precondrl.core.rules import Rule
from precondrl.core.trace import MemoryTracer
from precondrl.placements.compound import CompoundEnforcer, CompoundObserver, SlotSpec
from precondrl.placements.wrappers import MASK_KEY, Enforcer, Observer

__all__ = ["ActionReport", "CheckBNError", "CheckReport", "CounterExample", "DomainCheck", "Policy", "RandomPolicy",
           "RunSummary", "check_bn", "check_domain", "domain_check"]


class CheckBNError(PrecondError, ValueError):
    """check_bn was asked for something it cannot run (bad episode count, unknown domain option, ...)."""


class Policy(Protocol):
    """``policy(obs, env) -> action`` on the wrapped env (Observer: env actions; SE: navigation).

    ``env`` is the placement wrapper, so a policy may read ``env.get_wrapper_attr("evaluation")``
    or ``env.unwrapped``. An optional ``reset(seed)`` method is called before every episode.
    """

    def __call__(self, obs: Any, env: gym.Env[Any, Any]) -> Any: ...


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
        self._rng = np.random.default_rng(seed)

    def __call__(self, obs: Any, env: gym.Env[Any, Any]) -> Any:
        space = env.action_space
        if isinstance(space, gym.spaces.Discrete):
            return int(space.start) + int(self._rng.integers(int(space.n)))
        if isinstance(space, gym.spaces.Box) and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)):
            return self._rng.uniform(space.low, space.high).astype(space.dtype)
        raise ActionSpaceMismatchError(f"RandomPolicy samples Discrete or bounded Box spaces, got {space}; "
                                       "pass policy= a policy for this env")


@dataclass(frozen=True)
class CounterExample:
    """The first step that broke a property, with what is needed to replay and understand it."""

    run: str
    episode: int
    seed: int
    step: int
    explanation: str
    values_before: dict[str, bool]
    values_after: dict[str, bool]
    observation: Any


@dataclass(frozen=True)
class ActionReport:
    """What check_bn saw of one structural action (see the module docstring for the definitions)."""

    name: str
    action: int
    rule: str
    effect: str | None
    serves: str | None
    ran_rule_true: int
    ran_rule_false: int
    effect_followed: int  # of the ran_rule_true samples, those whose effect held after
    effect_appeared: int  # of the ran_rule_false samples, those whose effect went from false to true
    unsound: int
    incomplete: int
    inconclusive: int  # compound firings with the rule true, stopped before the effect window without the effect
    first_unsound: CounterExample | None
    first_incomplete: CounterExample | None
    mask_steps: int  # steps the env published its own action_mask
    mask_unsound: int
    mask_incomplete: int
    first_mask_unsound: CounterExample | None
    first_mask_incomplete: CounterExample | None
    se_rule_held: int
    se_candidate: int  # rule held and its served subgoal was g* (or it serves none)
    se_served_held: int  # rule held while its served subgoal already held
    se_fired: int
    sound: bool | None
    complete: bool | None
    dead: bool
    dead_reason: str | None

    @property
    def fired(self) -> int:
        """Samples under the Observer (steps, or firings of a compound slot) at which the action ran."""
        return self.ran_rule_true + self.ran_rule_false


@dataclass(frozen=True)
class RunSummary:
    """One run of ``episodes`` episodes: where (``observe``/``se``), which policy, how many steps, how many solved.

    ``solved``: episodes whose last ``info`` says ``is_success``, or, without that key, that ended
    ``terminated`` with a positive reward.
    """

    name: str
    placement: str
    episodes: int
    steps: int
    solved: int


@dataclass(frozen=True)
class CheckReport:
    """The result of :func:`check_bn`: one :class:`ActionReport` per structural action, and the runs."""

    bn: str
    env: str | None
    episodes: int
    seed: int
    effect_window: int
    env_mask: bool
    runs: tuple[RunSummary, ...]
    actions: tuple[ActionReport, ...]

    @property
    def unsound(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actions if a.sound is False)

    @property
    def incomplete(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actions if a.complete is False)

    @property
    def dead(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actions if a.dead)

    @property
    def untested(self) -> tuple[str, ...]:
        """Actions whose soundness could not be tested (no effect and no env mask, or never ran with the rule true)."""
        return tuple(a.name for a in self.actions if a.sound is None)

    @property
    def ok(self) -> bool:
        """No unsound rule and no dead action (incompleteness is reported, not failed)."""
        return not self.unsound and not self.dead

    @property
    def exit_code(self) -> int:
        """The CLI's exit status: 0 when :attr:`ok`, else 1."""
        return 0 if self.ok else 1

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for a, row in zip(self.actions, d["actions"], strict=True):
            row["fired"] = a.fired
        d.update(ok=self.ok, unsound=list(self.unsound), incomplete=list(self.incomplete), dead=list(self.dead),
                 untested=list(self.untested))
        out: dict[str, Any] = json.loads(json.dumps(d))  # plain JSON types (lists, not tuples)
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    def format_text(self) -> str:
        """A table per action, then each counter-example and dead-action diagnosis, then the verdict."""
        def yn(v: bool | None, no: str = "NO") -> str:
            return "untested" if v is None else ("yes" if v else no)

        obs_runs = ", ".join(f"{r.name} ({r.steps} steps, {r.solved}/{r.episodes} solved)" for r in self.runs
                             if r.placement == "observe")
        se_runs = ", ".join(f"{r.name} ({r.steps} steps, {r.solved}/{r.episodes} solved)" for r in self.runs
                            if r.placement == "se")
        lines = [f"check-bn {self.env or self.bn} (BN {self.bn!r}), {self.episodes} episodes per run, seed {self.seed}, "
                 f"effect window {self.effect_window} step(s)",
                 f"  under the Observer: {obs_runs}",
                 f"  under SE: {se_runs}",
                 f"  the env's own action_mask: {'compared' if self.env_mask else 'not published'}",
                 ""]
        head = ("action", "ran(rule T)", "effect followed", "ran(rule F)", "effect appeared", "sound", "complete",
                "SE rule held", "SE fired", "dead")
        rows = [head] + [(a.name, str(a.ran_rule_true), str(a.effect_followed), str(a.ran_rule_false),
                          str(a.effect_appeared), yn(a.sound), yn(a.complete, "no"), str(a.se_rule_held),
                          str(a.se_fired), "DEAD" if a.dead else "no") for a in self.actions]
        widths = [max(len(r[j]) for r in rows) for j in range(len(head))]
        lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
        lines.append("")
        for a in self.actions:
            lines.append(f"{a.name} (env action {a.action}): rule {a.rule!r}, effect {a.effect!r}, serves {a.serves!r}"
                         + (f", {a.inconclusive} firing(s) stopped before the effect window" if a.inconclusive else "")
                         + (f", env mask on {a.mask_steps} steps: {a.mask_unsound} unsound, {a.mask_incomplete} incomplete"
                            if a.mask_steps else ""))
            for what, ex in (("UNSOUND", a.first_unsound), ("incomplete", a.first_incomplete),
                             ("UNSOUND against the env's action_mask", a.first_mask_unsound),
                             ("incomplete against the env's action_mask", a.first_mask_incomplete)):
                if ex is not None:
                    lines.append(f"  {what}: first counter-example in run {ex.run!r}, episode seed {ex.seed}, step {ex.step}:")
                    lines += ["    " + line for line in ex.explanation.splitlines()]
            if a.dead:
                lines.append(f"  DEAD: {a.dead_reason}")
        verdict = "OK: every rule sound, no dead action" if self.ok else (
            "FAIL:" + (f" unsound {', '.join(self.unsound)}" if self.unsound else "")
            + (f" dead {', '.join(self.dead)}" if self.dead else ""))
        extra = []
        if self.incomplete:
            extra.append(f"incomplete (reported, not failed): {', '.join(self.incomplete)}")
        if self.untested:
            extra.append(f"untested soundness: {', '.join(self.untested)}")
        never = [a.name for a in self.actions if a.se_rule_held == 0]
        if never:
            extra.append(f"rule never held under SE (liveness untested): {', '.join(never)}")
        lines.append(verdict + ("; " + "; ".join(extra) if extra else ""))
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- internals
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


# ---------------------------------------------------------------------------------------------- the domains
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
        if self._policy is not None:
            self._policy.reset()

    def __call__(self, obs: Any, env: gym.Env[Any, Any]) -> int:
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
