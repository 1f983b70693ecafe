"""``jaxlight bench``: run the benchmark suite installed with jaxlight (:mod:`jaxlight.bench`)
and write its report."""

from __future__ import annotations

import os

from .shared import CommandError, info

SIZES = ("smoke", "quick", "full")


def add(sub) -> None:
    p = sub.add_parser("bench", help="run the benchmark suite and write its report (JSON, Markdown, PNG)",
                       description="Run the benchmark suite (the same as `python -m jaxlight.bench`) and write "
                       "into --out: every measurement as report.json, report.md and PNG plots.")
    p.add_argument("--size", choices=SIZES, default=None,
                   help="smoke (seconds), quick (under 5 minutes on 2 cores), full (under an hour; default)")
    p.add_argument("--quick", action="store_true", help="the same as --size quick")
    p.add_argument("--out", default="bench_out", help="the folder to write into (default bench_out)")
    p.add_argument("--only", nargs="+", metavar="SUITE", help="run only these suites")
    p.add_argument("--skip", nargs="+", metavar="SUITE", help="do not run these suites")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..bench import driver

    if args.quick and args.size not in (None, "quick"):
        raise CommandError(f"--quick and --size {args.size} contradict each other; give one")
    for opt in ("only", "skip"):
        bad = [s for s in getattr(args, opt) or () if s not in driver.SUITES]
        if bad:
            raise CommandError(f"--{opt} {' '.join(bad)}: unknown suite; allowed: {', '.join(driver.SUITES)}")
    out = os.path.abspath(args.out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise CommandError(f"--out {args.out}: exists and is not a folder")
    argv = ["--size", "quick" if args.quick else (args.size or "full"), "--out", out]
    argv += ["--only", *args.only] if args.only else []
    argv += ["--skip", *args.skip] if args.skip else []
    status = driver.main(argv)
    info(f"bench: wrote {os.path.join(out, 'report.md')}" + ("" if status == 0 else " (a suite failed: see there)"))
    return status
