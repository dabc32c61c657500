"""``precondrl`` command line: train, eval, table, report, reproduce, config, bench, bn, check-bn, audit, demo.

Exit status: 0 on success; 1 when ``check-bn`` finds an unsound rule or a dead action, or when
``audit`` finds a violation; 2 on an error (bad ENV id, option or path).

Examples::

    precondrl train minigrid-om-1dlh --placement se --steps 500000 --seed 0
    precondrl eval runs/minigrid-om-1dlh/se-s0 --episodes 500
    precondrl eval runs/minigrid-om-1dlh/baseline-s0 --placement sv
    precondrl table minigrid-om-1dlh --json
    precondrl report --out benchmarks/report
    precondrl reproduce --suite quick
    precondrl config astoria-taxi
    precondrl bench overhead minigrid-om-1dlh
    precondrl bn minigrid-om-1dlh --png bn.png
    precondrl check-bn minigrid-om-1dlh --episodes 50
    precondrl audit runs/minigrid-om-1dlh/se-s0
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from precondrl.core.errors import PrecondError
from precondrl.experiments.config_doc import add_config_parser, run_config
from precondrl.experiments.registry import AGENTS, DOMAINS, EVAL_ROWS, PLACEMENTS, REFERENCE_ROWS

__all__ = ["build_parser", "main"]


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _overrides(pairs: Sequence[str]) -> dict[str, Any]:
    out = {}
    for p in pairs:
        if "=" not in p:
            raise PrecondError(f"--set expects KEY=VALUE (e.g. --set ent_coef=0.02), got {p!r}")
        k, v = p.split("=", 1)
        out[k.strip()] = _parse_value(v)
    return out


def build_parser() -> argparse.ArgumentParser:
    """The ``precondrl`` command line: one subcommand per task (train, eval, table, report, reproduce, ...)."""
    ap = argparse.ArgumentParser(prog="precondrl", description="Action-precondition BNs for RL: SV, SE, SL.")
    sub = ap.add_subparsers(dest="cmd", required=True)

    t = sub.add_parser("train", help="train one (ENV, placement, seed) cell into a run directory")
    t.add_argument("env", help=f"one of {', '.join(DOMAINS)}")
    t.add_argument("--placement", default=None, metavar="PLACEMENT",
                   help=f"one of {', '.join(PLACEMENTS)} (default: baseline, or the resumed run's; "
                        f"{' and '.join(REFERENCE_ROWS)} are evaluation-only reference rows)")
    t.add_argument("--agent", default=None, metavar="AGENT",
                   help=f"one of {', '.join(AGENTS)} the domain trains (default: the domain's own; a peer such as "
                        "maskable_ppo is its own row)")
    t.add_argument("--steps", type=int, default=None, help="default: 500000, or the resumed run's")
    t.add_argument("--seed", type=int, default=None, help="default: 0, or the resumed run's")
    t.add_argument("--out", default=None, help="run directory (default runs/ENV/PLACEMENT-sSEED)")
    t.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its checkpoint, as it was started (--set takes only "
                        "checkpoint_every)")
    t.add_argument("--max-steps", type=int, default=None, help="env horizon (default: the paper's t_max)")
    t.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                   help="agent hyper-parameter overrides (repeatable: --set a=1 --set b=2 = --set a=1 b=2)")
    t.add_argument("--env-set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                   help="domain options, e.g. Fetch thresholds (--env-set hover=0.04)")
    t.add_argument("--apparatus", default=None, metavar="NAME",
                   help="a named apparatus of ENV (agent --set keys and domain options; precondrl config ENV lists "
                        "them), e.g. deep-utd2-ln-ebp-rank; --set and --env-set keys override its")
    t.add_argument("--no-progress", action="store_true")

    e = sub.add_parser("eval", help="success and normalised return of a run on fresh seeds")
    e.add_argument("run_dir")
    e.add_argument("--episodes", type=int, default=None, help="default: 500 (MiniGrid), 100 (Fetch)")
    e.add_argument("--placement", default=None, metavar="ROW", help=f"one of {', '.join(EVAL_ROWS)}, e.g. sv on a "
                                                                     "baseline run")
    e.add_argument("--seed", type=int, default=None, help="first evaluation seed (default 1000000)")
    e.add_argument("--deterministic", action="store_true", help="argmax actions instead of sampling")
    e.add_argument("--env-set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                   help="domain options over the run's own, for this evaluation only (recorded in the eval file), "
                        "e.g. the Fetch grasp zone SV verifies a baseline under")
    e.add_argument("--json", action="store_true")

    tb = sub.add_parser("table", help="the paper's table for ENV from result files, beside the paper's numbers")
    tb.add_argument("env")
    tb.add_argument("--json", action="store_true")
    tb.add_argument("--results", default="benchmarks/results")

    rp = sub.add_parser("report", help="every domain's tables, statistics, curves, BNs, traces and provenance as "
                                       "one self-contained HTML page plus Markdown")
    rp.add_argument("--results", action="append", default=None, metavar="DIR|ENV=DIR",
                    help="results folder of every domain (DIR/ENV/...) or of one (ENV=DIR); repeatable; default: the "
                         "canonical folders (precondrl.experiments.report.CANONICAL_RESULTS)")
    rp.add_argument("--out", default="benchmarks/report", help="output folder (default benchmarks/report)")
    rp.add_argument("--reps", type=int, default=None, help="bootstrap replications per interval (default 2000)")
    rp.add_argument("--seed", type=int, default=None, help="bootstrap seed (default 0)")

    b = sub.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="what", required=True)
    bo = bsub.add_parser("overhead", help="raw vs SE-wrapped env steps/s, side by side")
    bo.add_argument("env")
    bo.add_argument("--steps", type=int, default=5000)
    bo.add_argument("--repeats", type=int, default=12)
    bo.add_argument("--json", action="store_true")

    pl = sub.add_parser("plot", help="learning curves (mean line, std band over seeds) as a PNG")
    pl.add_argument("env")
    pl.add_argument("--results", default="benchmarks/results")
    pl.add_argument("--out", default=None, help="PNG path (default benchmarks/results/ENV/curves.png)")
    pl.add_argument("--run", default=None, help="astoria-taxi: the trained run whose route is drawn")
    pl.add_argument("--trip", type=int, default=0, help="astoria-taxi: index of the held-out trip")

    g = sub.add_parser("bn", help="draw the domain's precondition BN")
    g.add_argument("env")
    g.add_argument("--png", default=None, help="image file (.png/.svg)")
    g.add_argument("--dot", default=None, help="write the DOT source here")

    c = sub.add_parser("check-bn", help="run the real env: is every structural rule sound, complete, alive under SE?")
    c.add_argument("env")
    c.add_argument("--episodes", type=int, default=50, help="episodes per run (default 50)")
    c.add_argument("--seed", type=int, default=0, help="first reset seed (default 0); the same seed, the same report")
    c.add_argument("--env-set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                   help="domain options, e.g. --env-set graph=astoria-zone7 (astoria-taxi)")
    c.add_argument("--json", action="store_true", help="print the JSON report instead of the text")
    c.add_argument("--out", default=None, help="also write the JSON report to this file and the text beside it (.txt)")

    au = sub.add_parser("audit", help="re-check every traced event from its recorded values; counts against eval files")
    au.add_argument("paths", nargs="+", metavar="RUN_DIR|TRACE.jsonl",
                    help="run directories, trace files, or folders searched for trace_*.jsonl[.gz]")
    au.add_argument("--hold", nargs="*", action="extend", default=[], metavar="ACTION=RULE",
                    help="a compound slot's hold rule for traces without a config.json beside them (grasp=holding)")
    au.add_argument("--json", action="store_true", help="print the JSON report instead of the text")
    au.add_argument("--out", default=None, help="also write the JSON report to this file and the text beside it (.txt)")

    d = sub.add_parser("demo", help="train SE briefly and compare with a random policy and the raw env")
    d.add_argument("--steps", type=int, default=150_000)
    d.add_argument("--episodes", type=int, default=100)
    d.add_argument("--out", default="runs/demo")
    _add_reproduce(sub)
    add_config_parser(sub)
    return ap


# --- precondrl reproduce (experiments/reproduce.py) ---------------------------------------------------------------
def _add_reproduce(sub: Any) -> None:
    r = sub.add_parser(
        "reproduce", help="train, evaluate and tabulate a whole suite of cells (resumable), locally or on Ray",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Bring every cell of a suite (benchmarks/suites/SUITE.toml) to done: train it (an interrupted "
                    "one resumes\nfrom its checkpoint, a finished one is skipped), evaluate it, copy its result files "
                    "to RESULTS/ENV/METHOD-sSEED/;\nthen write the tables and the report.\n\n"
                    "Shared storage: with --backend ray --address, every worker writes the run and result folders "
                    "itself and the\ndriver reads them, so --runs and --results must be on a filesystem the driver "
                    "and every worker see at the\nsame path (and every node needs precondrl installed); a local Ray "
                    "instance or --backend local only needs this disk.")
    r.add_argument("--suite", default="quick", help="quick (every domain and placement, small budgets, <= 30 min on 2 "
                                                    "cores), paper (the committed cells) or a suite .toml file")
    r.add_argument("--env", choices=DOMAINS, default=None, help="only this domain's cells")
    r.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 of every row (default: the suite's)")
    r.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: subprocesses here; ray: Ray tasks declaring each cell's num_cpus (the ray extra)")
    r.add_argument("--address", default=None, help="an existing Ray cluster (default: start a local instance)")
    r.add_argument("--jobs", type=int, default=None, help="CPUs to use (local, or a local Ray instance); default all")
    r.add_argument("--results", default=None, help="result root (default: the suite's); the report goes to RESULTS/report")
    r.add_argument("--runs", default=None, help="run root, with the checkpoints (default: the suite's)")
    r.add_argument("--no-report", action="store_true", help="write the tables only")
    r.add_argument("--dry-run", action="store_true", help="print each cell's state and commands; run nothing")


def _cmd_reproduce(a: argparse.Namespace) -> int:
    from precondrl.experiments.reproduce import reproduce

    try:
        summary = reproduce(a.suite, env=a.env, seeds=a.seeds, backend=a.backend, address=a.address, jobs=a.jobs,
                            results=a.results, runs=a.runs, report=not a.no_report, dry_run=a.dry_run)
    except KeyboardInterrupt:
        print("precondrl: reproduce interrupted; the same command resumes every unfinished cell", file=sys.stderr)
        return 130
    for o in summary.outcomes:
        if o.status == "failed":
            print(f"precondrl: cell {o.key} failed (log {o.log})", file=sys.stderr)
    for err in summary.errors:
        print(f"precondrl: {err}", file=sys.stderr)
    return summary.exit_code
# --- end of precondrl reproduce -----------------------------------------------------------------------------------


def _cmd_train(a: argparse.Namespace) -> None:
    from precondrl.experiments.registry import get_domain
    from precondrl.experiments.run_config import RunConfig
    from precondrl.experiments.runs import resolve_cell, train

    given = {"placement": a.placement, "steps": a.steps, "seed": a.seed}

    def filled(defaults: dict[str, Any]) -> dict[str, Any]:
        return {k: defaults[k] if v is None else v for k, v in given.items()}

    cell = filled({"placement": "baseline", "steps": 500_000, "seed": 0})
    cell["placement"], _ = resolve_cell(get_domain(a.env), cell["placement"], a.agent)  # fails before any file
    out = a.out or Path("runs") / a.env / f"{cell['placement']}-s{cell['seed']}"
    if a.resume:  # what the command line leaves out comes from the run
        cell = filled(RunConfig.from_json(out).to_dict())
    run = train(a.env, cell["placement"], cell["steps"], cell["seed"], out, resume=a.resume, progress=not a.no_progress,
                max_steps=a.max_steps, agent_overrides=_overrides(a.set), env_config=_overrides(a.env_set), agent=a.agent,
                apparatus=a.apparatus)
    print(f"run written to {run}")


def _cmd_eval(a: argparse.Namespace) -> None:
    from precondrl.experiments.runs import EVAL_SEED, evaluate_run

    res = evaluate_run(a.run_dir, a.episodes, a.seed if a.seed is not None else EVAL_SEED, a.placement,
                       a.deterministic, _overrides(a.env_set))
    if a.json:
        print(json.dumps({k: v for k, v in res.items() if k not in ("success", "lengths")}, indent=1))
    else:
        norm = "" if res["norm_return"] is None else f", normalised return {res['norm_return']:.3f}"
        print(f"{res['placement']}: success {100 * res['success_rate']:.1f} % over {res['episodes']} episodes"
              f"{norm}, trace {res['trace_counts']}")


def _cmd_table(a: argparse.Namespace) -> None:
    from precondrl.experiments.table_text import format_table
    from precondrl.experiments.tables import collect_rows

    rows = collect_rows(a.env, a.results)
    print(json.dumps(rows, indent=1) if a.json else format_table(a.env, rows))


def _cmd_report(a: argparse.Namespace) -> None:
    from precondrl.experiments import stats
    from precondrl.experiments.report import build_report, resolve_results

    page, md = build_report(resolve_results(a.results), a.out,
                            reps=stats.DEFAULT_REPS if a.reps is None else a.reps,
                            seed=stats.DEFAULT_SEED if a.seed is None else a.seed)
    print(f"report written to {page} and {md}")


def _cmd_plot(a: argparse.Namespace) -> None:
    from precondrl.experiments.tables import collect_curves, plot_curves, reference_levels

    if a.env == "astoria-taxi":  # the street network with the agent's route beside the Dijkstra route
        from precondrl.domains.astoria.plot import plot_route

        if a.run is None:
            raise PrecondError("plot astoria-taxi draws a trained run's route: pass --run RUN_DIR")
        run = Path(a.run)
        out = plot_route(run / "agent", trip_index=a.trip, path=Path(a.out) if a.out else run / "route.png")
        print(f"route drawn to {out}")
        return

    curves = collect_curves(a.env, a.results)
    if not curves:
        raise PrecondError(f"no learning curves for {a.env!r} under {a.results!r}: train with precondrl train first")
    out = Path(a.out or f"{a.results}/{a.env}/curves.png")
    drawn = plot_curves(a.env, curves, out, references=reference_levels(a.env, a.results))
    print(f"curves of {', '.join(sorted(curves))} drawn to {drawn}")


def _cmd_bench(a: argparse.Namespace) -> None:
    from precondrl.experiments.bench import overhead

    res = overhead(a.env, a.steps, a.repeats)
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"raw {res['raw_steps_per_s']:.0f} steps/s, SE-wrapped {res['se_steps_per_s']:.0f} steps/s "
              f"({res['clock']}), ratio {res['ratio_median']:.3f} median of {res['chunks']} chunks "
              f"({res['ratio_min']:.3f}..{res['ratio_max']:.3f}), {res['ratio_total']:.3f} overall, on {res['cpu']}")


def _cmd_bn(a: argparse.Namespace) -> None:
    from precondrl.experiments.registry import get_domain

    bn = get_domain(a.env).make_bn()
    if a.dot:
        with open(a.dot, "w") as fh:
            fh.write(bn.to_dot())
        print(f"DOT written to {a.dot}")
    if a.png:
        print(f"BN drawn to {bn.render(a.png)}")
    if not a.dot and not a.png:
        print(json.dumps(bn.spec(), indent=1))


def _write_report(out: str | None, as_json: str, as_text: str) -> None:
    """Write the JSON report to ``out`` and the text beside it (same stem, ``.txt``)."""
    if out is None:
        return
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(as_json + "\n")
    path.with_suffix(".txt").write_text(as_text + "\n")


def _cmd_check_bn(a: argparse.Namespace) -> int:
    from precondrl.experiments.check_bn import check_domain

    report = check_domain(a.env, episodes=a.episodes, seed=a.seed, options=_overrides(a.env_set))
    text, as_json = report.format_text(), report.to_json()
    print(as_json if a.json else text)
    _write_report(a.out, as_json, text)
    return report.exit_code


def _cmd_audit(a: argparse.Namespace) -> int:
    from precondrl.core.audit import audit_path

    holds = {}
    for pair in a.hold:
        if "=" not in pair:
            raise PrecondError(f"--hold expects ACTION=RULE (e.g. --hold grasp=holding), got {pair!r}")
        k, v = pair.split("=", 1)
        holds[k.strip()] = v.strip()
    report = audit_path(a.paths, holds=holds)
    text, as_json = report.format_text(), json.dumps(report.to_dict(), indent=1)
    print(as_json if a.json else text)
    _write_report(a.out, as_json, text)
    return report.exit_code


def main(argv: Sequence[str] | None = None) -> int:
    """Run one ``precondrl`` command; returns its exit status (2 on a :class:`PrecondError`, printed)."""
    a = build_parser().parse_args(argv)
    try:
        if a.cmd == "demo":
            from precondrl.experiments.demo import demo

            demo(a.steps, a.episodes, a.out)
        else:
            cmds = {"train": _cmd_train, "eval": _cmd_eval, "table": _cmd_table, "bench": _cmd_bench, "bn": _cmd_bn,
                    "plot": _cmd_plot, "check-bn": _cmd_check_bn, "audit": _cmd_audit, "report": _cmd_report,
                    "reproduce": _cmd_reproduce, "config": run_config}
            return int(cmds[a.cmd](a) or 0)
    except PrecondError as err:
        print(f"precondrl: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
