"""What limits the paper recipe on a twin setup: the reachable band, the probing data's coverage, the model's static map.

For each setup, measured on the twin and on the paper recipe's model (``recipe="paper"``, seed 0, trained on the
committed probing data, from the training cache or trained now):

- the band the references ask for (the committed Table I references) and the band the probing trials visit;
- the share of the reference band (20 bins) that the probing trials visit, and the share of probing samples in it;
- the static map from saturation: the angle after 5 s at a constant command, for 25 commands over the range, on
  the twin and on the model, and their gap where the twin settles inside the reference band;
- PI (2, 30) on constant references in the reference band, on the model and on the twin (notebook 03's check).

Run::

    python benchmarks/setup_limits.py            # writes benchmarks/setup_limits.md

``ANODEC_CACHE_DIR`` picks the training cache (``benchmarks/paper_fidelity.py`` fills one).
"""

from __future__ import annotations

import platform
import sys
from pathlib import Path

import numpy as np
import torch


def static_map_twin(setup: int, levels: np.ndarray, n: int) -> np.ndarray:
    from anodec.paper import reproduce as rp
    from anodec.pipeline import run_trial

    out = []
    for i, u in enumerate(levels):
        trial = run_trial(rp.twin(setup, first_trial=rp.EVAL_TRIAL_BASE + 950 + i), np.full(n, u))
        out.append(float(np.mean(trial.phi[-20:])))
    return np.array(out)


def static_map_model(model, levels: np.ndarray, n: int, dt: float) -> np.ndarray:
    from anodec.integration import simulate_model

    u = torch.as_tensor(np.repeat(levels[:, None], n, axis=1)).to(model.A1.dtype)
    with torch.no_grad():
        phi = simulate_model(model, u, dt=dt).double().numpy()
    return phi[:, -20:].mean(axis=1)


def measure(setup: int) -> dict:
    from anodec.paper import reproduce as rp
    from anodec.paper.datasets import load_references

    data = rp.probing_data(setup)
    config = rp.TrainConfig(setup=setup, seed=0)
    model, _, _ = rp.learn_model(config, data, progress=False)
    refs = np.concatenate([r for rs in load_references(setup).values() for r in rs])
    lo, hi = float(refs.min()), float(refs.max())
    phi = data.phi.ravel()
    bins = np.linspace(lo, hi, 21)
    visited = np.histogram(phi, bins)[0] > 0
    n = data.u.shape[1]
    levels = np.linspace(data.u_min, data.u_max, 25)
    twin_map = static_map_twin(setup, levels, n)
    model_map = static_map_model(model, levels, n, data.dt)
    inside = (twin_map >= lo) & (twin_map <= hi)
    check = rp.model_closed_loop_check(setup, model, data)
    in_band = (check.reference >= lo) & (check.reference <= hi)
    return {
        "setup": setup, "ref_band_deg": (np.degrees(lo), np.degrees(hi)),
        "probe_band_deg": (float(np.degrees(phi.min())), float(np.degrees(phi.max()))),
        "bins_visited": float(visited.mean()), "probe_share_in_band": float(np.mean((phi >= lo) & (phi <= hi))),
        "levels": levels, "twin_map_deg": np.degrees(twin_map), "model_map_deg": np.degrees(model_map),
        "map_gap_deg": float(np.mean(np.abs(np.degrees(model_map - twin_map)[inside]))) if inside.any() else float("nan"),
        "n_inside": int(inside.sum()),
        "pi_model_deg": float(check.pid_rmse_model[in_band].mean()) if in_band.any() else float("nan"),
        "pi_twin_deg": float(check.pid_rmse_twin[in_band].mean()) if in_band.any() else float("nan"),
        "check": check,
    }


def main(argv=None) -> int:
    from anodec._version import source_commit

    out = Path("benchmarks/setup_limits.md")
    results = [measure(s) for s in (1, 2)]
    lines = [
        "# What limits the paper recipe on each twin setup",
        "",
        f"Written by `python benchmarks/setup_limits.py` at {source_commit()} on {platform.machine()}; the model is "
        "`recipe=\"paper\"`'s (the authors' conventions), seed 0, on the committed probing data. The static map: the "
        "angle after 5 s at a constant command, from saturation (as every trial starts).",
        "",
        "| setup | references' band (deg) | probing band (deg) | reference bins visited by probing | probing samples in the band "
        "| static-map gap model - twin in the band (deg) | PI (2, 30) on model / twin, constant refs in the band (deg) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['setup']} | {r['ref_band_deg'][0]:.1f} to {r['ref_band_deg'][1]:.1f} | {r['probe_band_deg'][0]:.1f} to "
            f"{r['probe_band_deg'][1]:.1f} | {100 * r['bins_visited']:.0f} % | {100 * r['probe_share_in_band']:.0f} % | "
            f"{r['map_gap_deg']:.2f} (over {r['n_inside']} commands) | {r['pi_model_deg']:.2f} / {r['pi_twin_deg']:.2f} |")
    lines += ["", "Static maps (deg) by command (bar):", ""]
    for r in results:
        lines += [f"Setup {r['setup']}:", "", "| u (bar) | twin | model |", "|---|---|---|"]
        lines += [f"| {u:.2f} | {a:.2f} | {b:.2f} |" for u, a, b in zip(r["levels"], r["twin_map_deg"], r["model_map_deg"])]
        lines.append("")
    text = "\n".join(lines) + "\n"
    out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
