"""Steady-state error of notebook 08's robust-recipe controller against the PI (2, 30) on the twin.

``python benchmarks/steady_offset.py [--setup 2]`` prints, for each step and double-step reference of Table I,
the mean tracking error over the last second and the mean command there. It uses notebook 08's cached design
(``anodec.paper.reproduce.robust_design``; without a cache entry it designs first, a few minutes).

Why it exists: the neural-ODE controller's back-calculation anti-windup adds ``aw (tanh(v) - v)`` to the
integrator state's derivative, and that term vanishes only at ``v = 0`` (mid-range command), not everywhere
inside the bounds. Where holding the reference needs a large command, the integrator settles where its own
input cancels that term: a steady offset of about ``atanh(aw (v - tanh(v)))`` rad.

``--anti-windup-zone C`` designs with ``RobustRecipe(anti_windup_zone=C)`` instead (the term
``aw (clip(v, -C, C) - v)``, zero while ``|v| <= C``; cached apart from notebook 08's design), so the
same table shows the offset with the leak-free form, and prints each family's mean RMSE against notebook 08's.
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
    p.add_argument("--anti-windup-zone", type=float, default=None, metavar="C",
                   help="design with RobustRecipe(anti_windup_zone=C) instead of notebook 08's recipe")
    a = p.parse_args(argv)
    recipe = None
    if a.anti_windup_zone is not None:
        from dataclasses import replace

        recipe = replace(rp.robust_recipe(), anti_windup_zone=a.anti_windup_zone)
    wide, trials, config = rp.run_robust_evaluation(a.setup, a.seed, progress=False, recipe=recipe)
    controller, _, _ = rp.robust_design(a.setup, a.seed, progress=False, recipe=recipe)  # cached by the line above
    zone = float(getattr(controller, "anti_windup_zone", 0.0))
    from anodec.controllers import NeuralODEController

    aw = float(controller.anti_windup) if isinstance(controller, NeuralODEController) else 0.0  # a kept PID: none
    lo, hi = float(getattr(controller, "u_min", -1.0)), float(getattr(controller, "u_max", 1.0))
    chosen = next((h["chosen"] for h in config["history"] if "chosen" in h), "?")
    print(f"Setup {a.setup}, seed {a.seed}: the robust recipe kept {chosen!r} (anti-windup gain aw = {aw:.3f}, "
          f"zone {zone:g})")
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
            leak = (v - max(-zone, min(zone, v))) if zone else (v - math.tanh(v))
            predicted = f"{math.degrees(math.atanh(aw * leak)):+.2f}"
        name = "robust recipe" if who == "anodec" else "PI (2, 30)"
        print(f"| {family} {index} | {name} | {math.degrees(float(np.mean(e))):+.2f} | {u:+.2f} | {predicted} |")
    if recipe is not None:
        base, _, _ = rp.run_robust_evaluation(a.setup, a.seed, progress=False)
        print()
        print(f"Mean RMSE (deg) per family, Setup {a.setup}: | family | PI (2, 30) | notebook 08's recipe | "
              f"anti_windup_zone={a.anti_windup_zone:g} |")
        for family, rows in wide.groupby("references", sort=False):
            ref = base[base.references == family]
            print(f"| {family} | {rows.pid_rmse.mean():.2f} | {ref.anodec_rmse.mean():.2f} | {rows.anodec_rmse.mean():.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
