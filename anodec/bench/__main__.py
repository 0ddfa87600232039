"""``python -m anodec.bench``: run (or resume) the control-quality sweep, write its summary and print its table.

Plants whose optional package is missing and methods that cannot run at the budget are left out, each with a
line saying why; the table shows the headline methods (``--full-table``: every method run).
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from typing import Sequence

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    from ..plants.suite import PLANTS
    from .methods import METHODS

    p = argparse.ArgumentParser(prog="python -m anodec.bench", description=__doc__)
    p.add_argument("--plants", nargs="+", default=None, metavar="NAME",
                   help=f"plants (default: all whose extras are installed; a line names each left out): {', '.join(PLANTS)}")
    p.add_argument("--methods", nargs="+", default=None, metavar="NAME", help=f"methods (default all): {', '.join(METHODS)}")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="seeds (default 0 1 2)")
    p.add_argument("--quick", action="store_true", help="tiny step counts, grids and 3 references (a smoke test; numbers meaningless)")
    p.add_argument("--model-steps", type=int, default=None, help="ANODEC model steps (default 50,000; quick 20)")
    p.add_argument("--controller-steps", type=int, default=None, help="ANODEC controller steps (default 12,000; quick 5)")
    p.add_argument("--oracle-grid", type=int, default=None, help="oracle grid points per axis (default 9)")
    p.add_argument("--out", default="benchmarks", help="results folder (default benchmarks); existing results are resumed")
    p.add_argument("--address", default=None, help="Ray cluster: auto or HOST:PORT (default: a local Ray, one worker per core)")
    p.add_argument("--workers", type=int, default=None, help="local Ray workers (default: one per core)")
    p.add_argument("--no-ray", action="store_true", help="run in this process even if ray is installed")
    p.add_argument("--report-only", action="store_true", help="only rewrite the summary (and README block) from the CSVs")
    p.add_argument("--readme", default=None, metavar="PATH", help="also rewrite the control-quality block of this README")
    p.add_argument("--full-table", action="store_true",
                   help="print every method's row (default: the headline methods; OUT/control_quality.md always has all)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    from ..plants.suite import PLANTS
    from .methods import METHODS, PAPER_BUDGET, QUICK_BUDGET, cannot_run
    from .report import HEADLINE_METHODS, scoreboard_text, write_readme_block, write_summary
    from .runner import run_sweep

    args = _parser().parse_args(argv)
    plants = args.plants or list(PLANTS)
    methods = args.methods or list(METHODS)
    for name in plants:
        if name not in PLANTS:
            print(f"error: unknown plant {name!r}; known: {', '.join(PLANTS)}", file=sys.stderr)
            return 2
        spec = PLANTS[name]
        if args.plants and not spec.available():
            print(f"error: plant {name!r} needs the optional {spec.requires!r} package: pip install 'anodec[{spec.requires}]'", file=sys.stderr)
            return 2
    for name in methods:
        if name not in METHODS:
            print(f"error: unknown method {name!r}; known: {', '.join(METHODS)}", file=sys.stderr)
            return 2
    budget = QUICK_BUDGET if args.quick else PAPER_BUDGET
    over = {k: v for k, v in (("model_steps", args.model_steps), ("controller_steps", args.controller_steps),
                              ("oracle_grid", args.oracle_grid)) if v is not None}
    budget = dataclasses.replace(budget, **over)
    if not args.report_only:
        left_out = {}
        for name in [p for p in plants if not PLANTS[p].available()]:
            spec = PLANTS[name]
            left_out[f"plant {name}"] = f"needs the optional {spec.requires!r} package (pip install 'anodec[{spec.requires}]')"
            plants.remove(name)
        for name in list(methods):
            reason = cannot_run(name, budget)
            if reason is not None:
                left_out[f"method {name}"] = reason
                methods.remove(name)
        for what, why in left_out.items():
            print(f"skipped {what}: {why}")
        cmd = "python -m anodec.bench " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
        rep = run_sweep(plants, methods, args.seeds, budget, args.out, address=args.address, workers=args.workers,
                        use_ray=False if args.no_ray else None,
                        meta={"command": cmd.strip(), **({"left_out": left_out} if left_out else {})})
        print(f"{rep.ran} task(s) run, {rep.skipped} already done, {rep.failed} failed; {rep.wall_s:.1f} s wall on {rep.backend} "
              f"with {rep.workers} worker(s)")
    path = write_summary(args.out)
    print()
    print(scoreboard_text(args.out, methods=None if args.full_table else HEADLINE_METHODS), end="")
    print(f"wrote {path}")
    if args.readme:
        write_readme_block(args.out, args.readme)
        print(f"updated {args.readme}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
