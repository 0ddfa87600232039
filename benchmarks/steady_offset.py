"""Steady-state error of notebook 08's robust-recipe controller against the PI (2, 30) on the twin.

``python benchmarks/steady_offset.py [--setup 2]`` prints, for each step and double-step reference of Table I,
the mean tracking error over the last second and the mean command there. It uses notebook 08's cached design
(``anodec.paper.reproduce.robust_design``; without a cache entry it designs first, a few minutes).

Why it exists: the neural-ODE controller's back-calculation anti-windup adds ``aw (tanh(v) - v)`` to the
integrator state's derivative, and that term vanishes only at ``v = 0`` (mid-range command), not everywhere
inside the bounds. Where holding the reference needs a large command, the integrator settles where its own
input cancels that term: a steady offset of about ``atanh(aw (v - tanh(v)))`` rad.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from anodec.paper import reproduce as rp


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--setup", type=int, choices=(1, 2), default=2, help="twin setup (default 2)")
    p.add_argument("--seed", type=int, default=0, help="design seed (default 0, as notebook 08)")
    a = p.parse_args(argv)
    _, trials, config = rp.run_robust_evaluation(a.setup, a.seed, progress=False)
    controller, _, _ = rp.robust_design(a.setup, a.seed, progress=False)  # cached by the evaluation above
    aw = float(getattr(controller, "anti_windup", 0.0))
    lo, hi = float(getattr(controller, "u_min", -1.0)), float(getattr(controller, "u_max", 1.0))
    chosen = next((h["chosen"] for h in config["history"] if "chosen" in h), "?")
    print(f"Setup {a.setup}, seed {a.seed}: the robust recipe kept {chosen!r} (anti-windup gain aw = {aw:.3f})")
    print("| reference | controller | mean error, last 1 s (deg) | mean u, last 1 s | predicted atanh(aw (v - tanh v)) (deg) |")
    print("|---|---|---|---|---|")
    for (family, index, who), tr in sorted(trials.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2])):
        if family == "spline":
            continue
        k = int(round(1.0 / (tr.t[1] - tr.t[0])))
        e = (tr.reference - tr.phi)[-k:]
        u = float(np.mean(tr.u[-k:]))
        predicted = "–"
        if who == "anodec" and aw > 0:
            v = math.atanh((u - 0.5 * (hi + lo)) / (0.5 * (hi - lo)))
            predicted = f"{math.degrees(math.atanh(aw * (v - math.tanh(v)))):+.2f}"
        name = "robust recipe" if who == "anodec" else "PI (2, 30)"
        print(f"| {family} {index} | {name} | {math.degrees(float(np.mean(e))):+.2f} | {u:+.2f} | {predicted} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
