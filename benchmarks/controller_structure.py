"""How much a PI loses inside the paper's controller class, per suite plant (no training involved).

    python benchmarks/controller_structure.py --out benchmarks/controller_structure.md

The robust recipe starts its neural controller as a PI (``anodec.controllers.pi_controller``):
an integrator state, the error low-passed with time constant ``tau`` as the proportional
path, and ``u = mid + half tanh(.)``. The paper's class has no direct feedthrough and no
anti-windup (``pi_controller(anti_windup=True)`` adds back-calculation on the integrator), and its deployed runtime computes ``u_k`` from the state before it has seen
``phi_k`` (one sample of delay the continuous training loop does not have). This script
scores, with the same gains (the ``pi_tuned`` gains of seed 0 in the scoreboard CSV given),
on each plant's 16 evaluation references:

- ``PID``: :class:`anodec.PID` (conditional-integration anti-windup), and without anti-windup;
- ``neural, tau``: ``pi_controller`` deployed as the paper's runtime does (output, then update);
- ``neural, update first``: the same controller, the state advanced with ``phi_k`` before ``u_k``
  is computed (a deployment variant, not what ``NeuralControllerRuntime`` does);
- ``neural, tau 5 ms, anti-windup``: ``pi_controller(anti_windup=True)``, tracking time
  ``T_t = kp / ki`` (and a quarter of it);
- ``neural, feedthrough``: ``pi_controller(feedthrough=True)``, the proportional path as direct
  feedthrough ``D [phi; ref]`` (no low-pass, no sample of delay), with and without anti-windup.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from anodec import PID, evaluate
from anodec.controllers import NeuralControllerRuntime, pi_controller
from anodec.plants.suite import evaluation_references, make_plant, plant_names


class _UpdateFirst(NeuralControllerRuntime):
    def step(self, phi: float, reference: float) -> float:
        self._w[0], self._w[1] = phi, reference
        self.xi = self.M @ self.xi + self.N @ self._w
        u_bar = math.tanh(float(self.a2 @ self.xi) + self.b2)
        return min(max((self.u_max - self.u_min) * (0.5 * u_bar + 0.5) + self.u_min, self.u_min), self.u_max)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--designs", type=Path, default=Path("benchmarks/robust/control_quality_designs.csv"),
                   help="scoreboard designs CSV with pi_tuned rows (their seed-0 gains are used)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/controller_structure.md"))
    args = p.parse_args()
    designs = pd.read_csv(args.designs)
    rows = []
    for plant in plant_names(available_only=True):
        d = designs[(designs.plant == plant) & (designs.method == "pi_tuned") & (designs.seed == 0)]
        if d.empty:
            continue
        info = json.loads(d.iloc[0]["info"])
        kp, ki = float(info["kp"]), float(info["ki"])
        rig = make_plant(plant, 0)
        lo, hi = float(rig.u_min), float(rig.u_max)
        variants = {
            "PID": PID(kp=kp, ki=ki, u_min=lo, u_max=hi),
            "PID, no anti-windup": PID(kp=kp, ki=ki, u_min=lo, u_max=hi, anti_windup=False),
            "neural, tau 20 ms": pi_controller(kp, ki, lo, hi, tau=0.02),
            "neural, tau 5 ms": pi_controller(kp, ki, lo, hi, tau=0.005),
            "neural, tau 5 ms, update first": _UpdateFirst(pi_controller(kp, ki, lo, hi, tau=0.005), float(rig.dt)),
            "neural, tau 5 ms, anti-windup": pi_controller(kp, ki, lo, hi, tau=0.005, anti_windup=True),
            "neural, tau 5 ms, anti-windup T_t/4": pi_controller(kp, ki, lo, hi, tau=0.005, anti_windup=True,
                                                                 tracking_time=0.25 * kp / ki if ki > 0 else None),
            "neural, feedthrough": pi_controller(kp, ki, lo, hi, feedthrough=True),
            "neural, feedthrough, anti-windup": pi_controller(kp, ki, lo, hi, feedthrough=True, anti_windup=True),
        }
        row = {"plant": plant, "kp": kp, "ki": ki}
        for name, c in variants.items():
            row[name] = float(np.mean([evaluate(make_plant(plant, 0), c, ref).rmse_deg
                                       for _, _, ref in evaluation_references(plant)]))
        rows.append(row)
    table = pd.DataFrame(rows)
    names = [c for c in table.columns if c not in ("plant", "kp", "ki")]
    lines = ["# A PI inside the paper's controller class", "",
             f"Produced by `python benchmarks/controller_structure.py --designs {args.designs} --out {args.out}`. "
             "Mean RMSE (deg) over each plant's 16 evaluation references, seed 0, gains of `pi_tuned` (seed 0).", "",
             "| plant | kp, ki | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for _, r in table.iterrows():
        lines.append(f"| {r.plant} | {r.kp:.3g}, {r.ki:.3g} | " + " | ".join(f"{r[n]:.2f}" for n in names) + " |")
    ratio = {n: float((table[n] / table["PID"]).mean()) for n in names}
    lines.append("| **mean ratio to PID** | | " + " | ".join(f"{ratio[n]:.2f}" for n in names) + " |")
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
