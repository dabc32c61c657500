"""What :func:`~precondrl.experiments.check_bn.check_bn` reports: :class:`CheckReport` and its parts.

One :class:`ActionReport` per structural action (how often it ran with its rule true and false,
what followed, the first :class:`CounterExample` of each property, what SE did with it) and one
:class:`RunSummary` per run; the definitions are in :mod:`precondrl.experiments.check_bn`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["ActionReport", "CheckReport", "CounterExample", "RunSummary"]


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
        """Actions with a sound violation (their rule held where the effect or the env's mask said no)."""
        return tuple(a.name for a in self.actions if a.sound is False)

    @property
    def incomplete(self) -> tuple[str, ...]:
        """Actions with a complete violation (their effect, or the env's mask, showed them working with the rule false)."""
        return tuple(a.name for a in self.actions if a.complete is False)

    @property
    def dead(self) -> tuple[str, ...]:
        """Actions whose rule held under SE, which never fired them."""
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
        """The report as plain JSON types, with the verdict lists (``ok``, ``unsound``, ...) and each action's ``fired``."""
        d = asdict(self)
        for a, row in zip(self.actions, d["actions"], strict=True):
            row["fired"] = a.fired
        d.update(ok=self.ok, unsound=list(self.unsound), incomplete=list(self.incomplete), dead=list(self.dead),
                 untested=list(self.untested))
        out: dict[str, Any] = json.loads(json.dumps(d))  # plain JSON types (lists, not tuples)
        return out

    def to_json(self) -> str:
        """:meth:`to_dict` as indented JSON (``precondrl check-bn --json``)."""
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
