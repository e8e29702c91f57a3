"""`mrta-eval`: settings from the command line and the environment, then the run and the report."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

from ..paths import RELEASE_BIN, REPO
from .catalogue import EXPERIMENTS
from .computation import computation
from .report import report
from .runner import Settings, evaluate, load, methods_for


def settings(args) -> Settings:
    mrta = Path(os.environ.get("MRTA_BIN", RELEASE_BIN))
    if not mrta.exists():
        raise SystemExit(f"error: {mrta} is missing: run `cargo build --release` (or set MRTA_BIN)")
    maps = Path(os.environ.get("MRTA_BENCH_MAPS", REPO.parent / "shared" / "maps"))
    if not maps.is_dir():
        if not args.quick:
            raise SystemExit(
                f"error: the benchmark maps are not at {maps}: set MRTA_BENCH_MAPS "
                "(or run --quick, which stands bundled maps in for them)"
            )
        print(f"warning: no benchmark maps at {maps}; bundled maps stand in (smoke run)", file=sys.stderr)
        maps = None
    if args.quick:
        out = args.out or REPO / "target" / "eval-quick"
        return Settings(out, True, mrta, maps, 3, args.budgets or [0.2, 1.0], 5.0, anytime=(0.05, 0.2))
    # 10 s rather than 30 s as the long budget: 16 cells x 100 instances x 30 s is 13 hours of one
    # core, and on a sample of hard cells 10 s already gets most of what 30 s adds over 1 s
    return Settings(args.out or REPO / "results", False, mrta, maps, 100, args.budgets or [1.0, 10.0], 60.0)


def budgets(text: str) -> list[float]:
    try:
        out = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: want seconds separated by commas, like 1,10") from None
    if not out or any(not (x > 0) for x in out):
        raise argparse.ArgumentTypeError(f"{text!r}: every budget must be more than 0 seconds")
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(
        prog="mrta-eval",
        description=sys.modules[__package__].__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Experiments: "
        + "; ".join(f"{e.key}: {e.title}" for e in EXPERIMENTS)
        + ". Experiment 5 (ablations) and 7 (computation) are tables over the others.",
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="3 instances per cell, OR-Tools at 0.2 s and 1 s, the MILP at 5 s: a run of minutes "
        "(results under the output folder, docs/ untouched)",
    )
    ap.add_argument(
        "--check",
        action="store_true",
        help="the bounded run CI asserts on: 3 instances of 4 cells, every method compared with results/ "
        "(exit status 1 on a disagreement; see suite/check.py)",
    )
    ap.add_argument("--only", help="comma-separated experiment keys (default: all)")
    ap.add_argument(
        "--out",
        type=Path,
        help="cache folder (default results/, or target/eval-quick); with --out the report is written there too, "
        "not to docs/",
    )
    ap.add_argument("--report-only", action="store_true", help="write the report from what is cached")
    ap.add_argument(
        "--skip-slow",
        action="store_true",
        help="leave out solver budgets over 1 s, VROOM, plan-100 and the MILP where it is built (hours); the "
        "report marks them pending",
    )
    ap.add_argument(
        "--cells",
        metavar="NAME,NAME",
        help="run only these cells of the chosen experiments (e.g. hard3-complex,hard4-150); the report still "
        "covers every cached result",
    )
    ap.add_argument(
        "--methods",
        metavar="M,M",
        help="run only these methods (their labels in RESULTS.md, e.g. pyvrp-10s,vroom,plan-100), slow ones included",
    )
    ap.add_argument(
        "--budgets",
        type=budgets,
        metavar="S,S",
        help="OR-Tools time budgets in seconds per instance (default 1,10; --quick 0.2,1)",
    )
    ap.add_argument(
        "--jobs",
        type=int,
        default=1,
        metavar="N",
        help="solver instances at a time, one process and one thread each (default 1; the "
        "budgets are wall-clock, so keep N at most the idle cores)",
    )
    args = ap.parse_args(argv)
    if args.jobs < 1:
        raise SystemExit(f"error: --jobs {args.jobs}: need at least 1")
    if args.check:
        from .check import check

        s = settings(args)
        if s.maps is None:
            raise SystemExit(
                "error: --check compares with results/, which ran on the benchmark maps: set MRTA_BENCH_MAPS"
            )
        check(args.out or REPO / "target" / "eval-check", s.mrta, s.maps, args.jobs)
        return
    s = settings(args)
    s.skip_slow, s.jobs = args.skip_slow, args.jobs
    keys = args.only.split(",") if args.only else [e.key for e in EXPERIMENTS]
    unknown = [k for k in keys if k not in {e.key for e in EXPERIMENTS} | {"7"}]
    if unknown:
        raise SystemExit(
            f"error: --only {','.join(unknown)}: no such experiment (have {', '.join(e.key for e in EXPERIMENTS)})"
        )
    exps = [e for e in EXPERIMENTS if e.key in keys]
    if args.cells:
        cells = set(args.cells.split(","))
        unknown = cells - {c.name for e in exps for c in e.cells}
        if unknown:
            raise SystemExit(f"error: --cells {','.join(sorted(unknown))}: no such cell in the chosen experiments")
        exps = [dataclasses.replace(e, cells=[c for c in e.cells if c.name in cells]) for e in exps]
    if args.methods:
        s.methods = set(args.methods.split(","))
        known = {m for e in exps for c in e.cells for m in methods_for(e, c, s)}
        if s.methods - known:
            raise SystemExit(
                f"error: --methods {','.join(sorted(s.methods - known))}: not run on the chosen cells "
                f"(they run {', '.join(sorted(known))})"
            )
    if not args.report_only:
        evaluate([e for e in exps if e.cells], s)
        if not args.only or "7" in keys:
            computation(s)
    # docs/ holds the full suite's report from the default cache; any other run reports beside its cache
    if s.quick or args.out:
        md, figures = s.out / "RESULTS.md", s.out / "figures"
    else:
        md, figures = REPO / "docs" / "RESULTS.md", REPO / "docs" / "figures"
    report([e for e in EXPERIMENTS if any(load(c, s) for c in e.cells)], s, md, figures)


if __name__ == "__main__":
    main()
