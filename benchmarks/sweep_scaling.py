"""Wall time of one quick sweep on a local Ray with 1 and with 2 workers, measured in one run.

``python benchmarks/sweep_scaling.py --markdown benchmarks/sweep_scaling.md``. Each sweep runs
into a fresh temporary folder (nothing resumed); the wall time includes starting Ray. On a
machine shared with other work the ratio says as much about the load as about Ray: the load
average before and after is printed with it.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

from anodec.bench import QUICK_BUDGET, run_sweep
from anodec.plants import plant_names


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--methods", nargs="+", default=["pi_tuned", "pi_oracle", "anodec_paper"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--markdown", default=None)
    args = p.parse_args(argv)
    plants = plant_names(available_only=True)
    load0 = os.getloadavg()
    walls = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            rep = run_sweep(plants, args.methods, args.seeds, QUICK_BUDGET, out, workers=workers, use_ray=True, log=None)
            walls[workers] = (time.perf_counter() - start, rep)
    load1 = os.getloadavg()
    (w1, r1), (w2, r2) = walls[1], walls[2]
    text = (
        f"Measured by `python benchmarks/sweep_scaling.py --markdown benchmarks/sweep_scaling.md` on {platform.processor() or platform.machine()} "
        f"({os.cpu_count()} cores, shared with other work: load average {load0[0]:.1f} before, {load1[0]:.1f} after), "
        f"{time.strftime('%Y-%m-%d', time.gmtime())}. One quick sweep (`--quick` budget), {r1.tasks} tasks "
        f"({len(plants)} plants x {len(args.seeds)} seed(s) x {', '.join(args.methods)}), local Ray:\n\n"
        f"| workers | wall s (Ray start included) | of it Ray start s | sum of task times s | failed |\n|---|---|---|---|---|\n"
        f"| 1 | {w1:.1f} | {r1.startup_s:.1f} | {r1.task_time_s:.1f} | {r1.failed} |\n"
        f"| 2 | {w2:.1f} | {r2.startup_s:.1f} | {r2.task_time_s:.1f} | {r2.failed} |\n\n"
        f"Ratio wall(1) / wall(2) = {w1 / w2:.2f}; without Ray's start {(w1 - r1.startup_s) / (w2 - r2.startup_s):.2f}.\n"
    )
    print(text)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
