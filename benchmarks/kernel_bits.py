"""Bits of the kernels and of short trainings, to compare two checkouts (issue 29: a speed-up must keep every bit).

``python benchmarks/kernel_bits.py OUT.npz`` writes the outputs and gradients of every kernel form (both
dtypes; model and closed loop; 8- and 64-lane layouts; each hold, anti-windup and its zone, feedthrough; all
gradients and the controller's only), two tiny ``RobustRecipe`` designs (their models and fit histories),
``fit_controller_ensemble`` from a PI start with anti-windup and feedthrough (both holds), ``fit_controller``
and ``fit_model`` (both holds). Run it under two checkouts (``PYTHONPATH=<checkout>``, each with its own
numba cache) and compare with ``python benchmarks/kernel_bits.py --compare A.npz B.npz`` (the designs'
histories, which hold rig times, are left out of the comparison).
"""

from __future__ import annotations

import os
import sys

os.environ["ANODEC_KERNEL_PREFETCH"] = "0"
import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


def compare(a_path: str, b_path: str) -> int:
    a, b = np.load(a_path), np.load(b_path)
    keys = [k for k in a.files if not k.endswith(".hist")]
    if sorted(keys) != sorted(k for k in b.files if not k.endswith(".hist")):
        print("the two files hold different cases")
        return 1
    bad = [k for k in keys if not np.array_equal(a[k], b[k])]
    print(f"compared {len(keys)} arrays: {len(bad)} differ" + (f": {bad[:20]}" if bad else ""))
    return 1 if bad else 0


def main() -> int:
    if sys.argv[1] == "--compare":
        return compare(sys.argv[2], sys.argv[3])
    import anodec
    from anodec import kernels as K

    print(anodec.__file__)
    out = {}
    for dtype in (torch.float32, torch.float64):
        g = torch.Generator().manual_seed(5)
        L, Lc, N = 9, 5, 120
        mp = [(0.4 * torch.randn(*s, generator=g, dtype=dtype)).requires_grad_() for s in ((L, L + 1), (L,), (1, L), (1,))]
        cp = [(0.4 * torch.randn(*s, generator=g, dtype=dtype)).requires_grad_() for s in ((Lc, Lc + 2), (Lc,), (1, Lc), (1,))]
        cD = (0.1 * torch.randn(1, 2, generator=g, dtype=dtype)).requires_grad_()
        for B in (3, 5, 20, 30):
            u = torch.randn(B, N, generator=g, dtype=dtype).requires_grad_()
            for hold in ("linear", "zoh"):
                phi = K.model_rollout(mp[0], mp[1], mp[2], mp[3], u, 0.01, hold=hold)
                for i, t in enumerate([phi, *torch.autograd.grad((phi * torch.linspace(-1, 1, N, dtype=dtype)).sum(), [*mp, u])]):
                    out[f"m{dtype}{B}{hold}{i}"] = t.detach().numpy().copy()
        for B in (4, 16, 24, 25, 50):
            for co in (False, True):
                ref = (0.8 * torch.rand(B, N, generator=g, dtype=dtype)).requires_grad_(not co)
                for hold in ("linear", "zoh"):
                    for aw, awz in ((0.0, 0.0), (0.7, 0.0), (0.7, 0.6)):
                        for ft in (False, True):
                            m = [p.detach() for p in mp] if co else mp
                            phi, uu = K.closed_loop_rollout(m[0], m[1], m[2], m[3], cp[0], cp[1], cp[2], cp[3], ref,
                                                            0.01, -1.5, 1.5, hold=hold, anti_windup=aw,
                                                            anti_windup_zone=awz, cD=cD if ft else None)
                            ins = ([] if co else [*mp, ref]) + [*cp] + ([cD] if ft else [])
                            gr = torch.autograd.grad(((phi - ref) ** 2).mean() + 1e-3 * (uu ** 2).mean(), ins)
                            for i, t in enumerate([phi, uu, *gr]):
                                out[f"c{dtype}{B}{co}{hold}{aw}{awz}{ft}{i}"] = t.detach().numpy().copy()
    from dataclasses import replace

    from anodec import design
    from anodec.controllers import pi_controller
    from anodec.models import NeuralODEModel
    from anodec.plants.suite import make_plant
    from anodec.robust import RobustRecipe
    from anodec.training import fit_controller, fit_controller_ensemble, fit_model
    def put(prefix, obj):
        if hasattr(obj, "state_dict"):
            for k, v in obj.state_dict().items():
                out[f"{prefix}.{k}"] = v.detach().numpy().copy()
    def putfit(prefix, fit):
        out[f"{prefix}.train"] = np.array(fit.history["train_loss"], dtype=np.float64)
        out[f"{prefix}.val"] = np.array(fit.history["val_loss"], dtype=np.float64)
        for st, (_bs, params) in fit.snapshots.items():
            for k, v in params.items():
                out[f"{prefix}.snap{st}.{k}"] = v.detach().numpy().copy()
    TINY = RobustRecipe(ensemble=2, n_trials=3, model_steps=15, refit_steps=5, controller_steps=6, retrain_steps=3,
                        batch_size=4, pool_size=8, loop_references=1)
    for name, rec in (("tiny", TINY), ("tiny16zoh", replace(TINY, batch_size=16, pool_size=32, hold="zoh", controller_steps=10))):
        r = design(make_plant("dead_time", 0), seed=0, recipe=rec, trial_duration=1.0, progress=False)
        put(f"d{name}.ctl", r.controller); putfit(f"d{name}.cfit", r.controller_fit); putfit(f"d{name}.mfit", r.model_fit)
        for i, m in enumerate(r.ensemble): put(f"d{name}.ens{i}", m)
        vals = []
        for h in r.config.get("history", []):
            for k in sorted(h):
                v = h[k]
                if isinstance(v, (int, float)) and not isinstance(v, bool): vals.append(float(v))
                elif isinstance(v, (list, tuple)) and all(isinstance(x, (int, float)) for x in v): vals += [float(x) for x in v]
        out[f"d{name}.hist"] = np.array(vals)
        print(name, "history values", len(vals))
        print(name, type(r.controller).__name__, len(r.controller_fit.history["train_loss"]))
    f32 = torch.float32
    models = [NeuralODEModel(9, seed=i, dtype=f32) for i in range(2)]
    g = torch.Generator().manual_seed(3)
    refs = (-0.4 + 0.8 * torch.rand(40, 1, generator=g, dtype=f32)).expand(40, 300).contiguous()
    for hold in ("linear", "zoh"):
        pi = pi_controller(2.0, 4.0, -6.0, 6.0, dtype=f32, anti_windup=True, feedthrough=True)
        c, fit = fit_controller_ensemble(models, pi, refs, refs[:24], dt=0.01, steps=12, batch_size=16, val_every=4, progress=False, hold=hold)
        put(f"ens{hold}.ctl", c); putfit(f"ens{hold}.fit", fit)
    for hold in ("linear", "zoh"):
        c, fit = fit_controller(models[0], phi_min=-0.5, phi_max=0.5, u_min=-6.0, u_max=6.0, duration=3.0, steps=6,
                                val_every=3, progress=False, hold=hold)
        put(f"fc{hold}.ctl", c); putfit(f"fc{hold}.fit", fit)
    m = NeuralODEModel(9, seed=4, dtype=f32)
    t = torch.arange(300, dtype=f32) * 0.01
    u = 2.0 * torch.sin(2 * torch.pi * (0.2 + 2 * torch.rand(5, 1, generator=g, dtype=f32)) * t)
    phi = 0.3 * torch.tanh(torch.cumsum(u, dim=1) * 0.01)
    for hold in ("linear", "zoh"):
        mm, fit = fit_model(u, phi, u[:2], phi[:2], dt=0.01, steps=10, val_every=5, progress=False, hold=hold)
        put(f"fm{hold}.m", mm); putfit(f"fm{hold}.fit", fit)
    np.savez(sys.argv[1], **out)
    print("saved", len(out))

    return 0


if __name__ == "__main__":
    sys.exit(main())
