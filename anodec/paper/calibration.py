"""Calibration of the digital twin against the twin spec's section-8 targets (``docs/twin.md``).

``python -m anodec.paper.calibration --calibration-table`` measures the checks on the
nominal twin and rewrites the ``calibration`` and ``params`` blocks of ``docs/twin.md``;
``--param-table`` prints the parameter table. The closed-loop rows use the paper's PI
baseline and the committed evaluation references, hence this module lives in
:mod:`anodec.paper` (it was part of ``anodec/twin.py``).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from .._io import write_block
from ..controllers import PID
from ..pipeline import evaluate, run_trial
from ..plants.twin import PneumaticArmTwin, _run, param_table_markdown, sarosi_force, setup_params, static_angle
from .datasets import load_references
from .setups import baseline_pid

__all__ = [
    "calibration_measurements",
    "closed_loop_measurements",
    "calibration_table_markdown",
    "write_block",
    "main",
]


def _fine(twin: PneumaticArmTwin, u_1ms: np.ndarray, *, precondition: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """True angle and pressures at every 1 ms substep for a 1 ms-resolution input (no sensor)."""
    twin.reset(precondition=precondition)
    n = u_1ms.shape[0]
    phi = np.empty(n)
    p = np.empty((n, 2))
    _run(twin._x, twin._slip, twin._xi, twin._ubuf, twin._pv, twin._dist, np.ascontiguousarray(u_1ms, float), 1, 0,
         phi, p)
    return phi, p


def _rise_time(y: np.ndarray, dt: float, y0: float, y1: float) -> float:
    lo, hi = y0 + 0.1 * (y1 - y0), y0 + 0.9 * (y1 - y0)
    s = np.sign(y1 - y0)
    i10 = int(np.argmax(s * (y - lo) >= 0))
    i90 = int(np.argmax(s * (y - hi) >= 0))
    return (i90 - i10) * dt


def calibration_measurements(data_root: str = "data") -> list[dict]:
    """Measure the spec's section-8 checks on the nominal twin.

    Parameters
    ----------
    data_root : str
        Folder with the committed evaluation references (for the PI checks).

    Returns
    -------
    list of dict
        Rows with ``id``, ``check``, ``target``, ``measured`` (str), ``ok`` (bool)
        and the raw ``value`` (float or tuple).
    """
    rows: list[dict] = []

    def add(cid, check, target, value, ok, fmt):
        rows.append({"id": cid, "check": check, "target": target, "value": value, "ok": bool(ok),
                     "measured": fmt.format(*np.atleast_1d(value))})

    q1 = setup_params(1)
    # 2: static angle and stiffness of the force map
    phi6 = static_angle(6.0, q1)
    dphi = 1e-4
    e = q1.r * dphi / q1.L0
    k0 = -float(q1.r * (sarosi_force(q1.p_m, q1.eps0 + e, q1) - sarosi_force(q1.p_m, q1.eps0 - e, q1))) / dphi
    add("2", "static phi(u=6) [rad]; K(0) [N m/rad]", "0.9-1.0; 4-6", (phi6, k0), 0.9 <= phi6 <= 1.0 and 4 <= k0 <= 6,
        "{:.3f}; {:.2f}")
    # 3: pressure rise 10-90 %
    tw = PneumaticArmTwin(1, 0)
    u = np.concatenate([np.zeros(500), np.full(500, 2.0)])
    _, p = _fine(tw, u)
    r1 = _rise_time(p[500:, 0], 1e-3, p[499, 0], p[-1, 0])
    u = np.concatenate([np.full(1000, -6.0), np.full(1000, 6.0)])
    _, p = _fine(tw, u)
    r6 = _rise_time(p[1000:, 0], 1e-3, p[999, 0], p[-1, 0])
    add("3", "pressure rise 10-90 %: 1 bar step; 0->6 bar [ms]", "30-60; <=150", (r1 * 1e3, r6 * 1e3),
        0.030 <= r1 <= 0.060 and r6 <= 0.150, "{:.0f}; {:.0f}")
    # 4: open-loop step u 0 -> 2 bar from rest (Setup 1)
    phi = tw.simulate_open_loop(np.full(100, 2.0), precondition=False, measured=False)
    final = phi[-1]  # at t+1 s: what follows is creep (check 7)
    over = max(0.0, (phi.max() - final) / (final - phi[0]))  # pyright: ignore[reportAttributeAccessIssue]
    rise = _rise_time(phi, tw.dt, phi[0], final)  # pyright: ignore[reportArgumentType]
    add("4", "open-loop step u 0->2 bar (S1), final = value at t+1 s: overshoot [%]; rise 10-90 % [s]", "<10; 0.15-0.35",
        (100 * over, rise), over < 0.10 and 0.15 <= rise <= 0.35, "{:.1f}; {:.2f}")
    # 5: small-signal gain
    def gain(freq: float) -> float:
        T = max(5.0 / freq, 4.0)
        n = int(round(T / tw.dt))
        t = np.arange(n) * tw.dt
        y = tw.simulate_open_loop(np.sin(2 * np.pi * freq * t), precondition=False, measured=False)[1:]
        m = t >= t[-1] - np.floor(2.0 * freq) / freq if freq >= 1 else t >= T / 2  # the last whole cycles
        tt = t[m] + tw.dt
        A = np.column_stack([np.sin(2 * np.pi * freq * tt), np.cos(2 * np.pi * freq * tt), np.ones(tt.size)])
        c = np.linalg.lstsq(A, y[m], rcond=None)[0]  # pyright: ignore[reportArgumentType, reportCallIssue]
        return float(np.hypot(c[0], c[1]))

    g0 = gain(0.2)
    g = tuple(gain(f) / g0 for f in (1.0, 2.0, 4.0))
    add("5", "small-signal gain (1 bar) vs 0.2 Hz at 1/2/4 Hz", "-3 dB (0.71) between 1 and 2 Hz", g,
        g[0] >= 0.6 and g[1] <= 0.8 and g[2] < g[1], "{:.2f}/{:.2f}/{:.2f}")
    # 6: hysteresis loop width under a +-5 bar triangle
    def loop_width(period: float) -> float:
        n = int(round(2 * period / tw.dt))
        t = np.arange(n) * tw.dt
        tri = 5.0 * (2.0 / np.pi) * np.arcsin(np.sin(2 * np.pi * t / period))
        y = tw.simulate_open_loop(tri, precondition=False, measured=False)[1:]
        sel = t >= period
        uu, yy = tri[sel], y[sel]  # pyright: ignore[reportArgumentType, reportCallIssue]
        du = np.gradient(uu)
        up = np.interp(0.0, uu[du > 0][np.argsort(uu[du > 0])], yy[du > 0][np.argsort(uu[du > 0])])
        dn = np.interp(0.0, uu[du < 0][np.argsort(uu[du < 0])], yy[du < 0][np.argsort(uu[du < 0])])
        return abs(dn - up) / (yy.max() - yy.min())

    w400, w40 = loop_width(400.0), loop_width(40.0)
    add("6", "hysteresis loop width at u=0 / span, +-5 bar triangle: T=400 s; T=40 s [%]", "5-10; 10-16",
        (100 * w400, 100 * w40), 0.05 <= w400 <= 0.10 and 0.10 <= w40 <= 0.16, "{:.1f}; {:.1f}")
    # 7: creep
    phi = tw.simulate_open_loop(np.concatenate([np.zeros(100), np.full(2100, 2.0)]), precondition=False,
                                measured=False)
    y0, y1, y20 = phi[100], phi[200], phi[2100]  # pyright: ignore[reportGeneralTypeIssues]
    creep = (y20 - y1) / (y20 - y0)
    add("7", "creep: drift t+1 s..t+20 s after a 0->2 bar step / total [%]", "10-20", 100 * creep,
        0.10 <= creep <= 0.20, "{:.1f}")
    # 8-11: closed loop on the committed references
    rows.extend(closed_loop_measurements(data_root))
    # 12: determinism and h-convergence
    a = PneumaticArmTwin(1, 3).simulate_open_loop(np.sin(np.arange(500) * 0.02) * 5)
    b = PneumaticArmTwin(1, 3).simulate_open_loop(np.sin(np.arange(500) * 0.02) * 5)
    uu = 5 * np.sin(2 * np.pi * 0.7 * np.arange(500) * 0.01)
    ref = PneumaticArmTwin(1, 0, params=dataclasses.replace(q1, h=0.00025)).simulate_open_loop(uu, measured=False)
    nom = PneumaticArmTwin(1, 0).simulate_open_loop(uu, measured=False)
    dh = float(np.degrees(np.max(np.abs(ref - nom))))  # pyright: ignore[reportOperatorIssue]
    add("12", "determinism (same seed); h-convergence 1 ms vs 0.25 ms, max abs dphi [deg]", "identical; <0.2",
        (float(np.array_equal(a, b)), dh), np.array_equal(a, b) and dh < 0.2, "{:.0f}; {:.3f}")
    rows.sort(key=lambda r: float(r["id"].rstrip("ab")) + (0.1 if r["id"].endswith("b") else 0))
    return rows


def closed_loop_measurements(data_root: str = "data") -> list[dict]:
    """PI and tuned-PID checks (spec section 8, rows 8-11) on the committed evaluation references."""
    rows = []
    pi = baseline_pid()
    ff = PID(kp=8.0, ki=60.0, kd=0.3, feedforward=3.0)
    res: dict = {}
    for setup in (1, 2):
        refs = load_references(setup, data_root)
        tw = PneumaticArmTwin(setup, 0)
        for fam, rs in refs.items():
            for name, ctrl in (("pi", pi), ("ff", ff)):
                vals = [evaluate(tw, ctrl, r).rmse_deg for r in rs]
                res[setup, fam, name] = (float(np.mean(vals)), float(np.std(vals)))
    s1 = [res[1, f, "pi"][0] for f in ("step", "double_step", "spline")]
    rows.append({"id": "8", "check": "PI, Setup 1: steps / double steps / splines, mean RMSE [deg]",
                 "target": "10-14 / 10-14 / 7-11 (paper 12.9/12.9/10.0)", "value": tuple(s1),
                 "ok": 10 <= s1[0] <= 14 and 10 <= s1[1] <= 14 and 7 <= s1[2] <= 11,
                 "measured": "{:.1f} / {:.1f} / {:.1f}".format(*s1)})
    s2 = [res[2, f, "pi"][0] for f in ("step", "double_step", "spline")]
    rows.append({"id": "10", "check": "PI, Setup 2: steps / double steps / splines, mean RMSE [deg]",
                 "target": "stable, 3-10 each (paper 4.0/9.5/4.6)", "value": tuple(s2),
                 "ok": all(3 <= v <= 10 for v in s2), "measured": "{:.1f} / {:.1f} / {:.1f}".format(*s2)})
    # 9: overshoot of PI on a 0.5 rad step from rest at 0 (Setup 2)
    tw = PneumaticArmTwin(2, 0, precondition_time=0.0)
    tr = run_trial(tw, controller=pi, reference=np.full(400, 0.5))
    over = max(0.0, (tr.phi.max() - 0.5) / 0.5)
    rows.append({"id": "9", "check": "PI, Setup 2: overshoot on a 0.5 rad step from rest [%]", "target": "<10",
                 "value": 100 * over, "ok": over < 0.10, "measured": f"{100 * over:.1f}"})
    f1 = [res[1, f, "ff"][0] for f in ("step", "spline")]
    rows.append({"id": "11", "check": "headroom: PID+FF (kp 8, ki 60, kd 0.3, FF 3) S1 steps / splines [deg]",
                 "target": "<=11 / <=5 (ANODEC 10.0/4.5), clearly below PI", "value": tuple(f1),
                 "ok": f1[0] <= 11 and f1[1] <= 5 and f1[1] < 0.7 * s1[2],
                 "measured": "{:.1f} / {:.1f}".format(*f1)})
    detail = "; ".join(f"S{s} {f} PI {res[s, f, 'pi'][0]:.1f}±{res[s, f, 'pi'][1]:.1f}, "
                       f"PID+FF {res[s, f, 'ff'][0]:.1f}±{res[s, f, 'ff'][1]:.1f}"
                       for s in (1, 2) for f in ("step", "double_step", "spline"))
    rows.append({"id": "11b", "check": "per family mean±std (info)", "target": "paper Table I", "value": res,
                 "ok": True, "measured": detail})
    return rows


def calibration_table_markdown(data_root: str = "data") -> str:
    """The measured-vs-target calibration table (Markdown), computed now."""
    lines = ["| # | check | target | measured | ok |", "|---|---|---|---|---|"]
    for r in calibration_measurements(data_root):
        lines.append(f"| {r['id']} | {r['check']} | {r['target']} | {r['measured']} | {'yes' if r['ok'] else 'NO'} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``--param-table`` prints the parameters, ``--calibration-table`` writes docs/twin.md."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m anodec.paper.calibration", description=main.__doc__)
    ap.add_argument("--param-table", action="store_true", help="print the parameter table (Markdown)")
    ap.add_argument("--calibration-table", action="store_true", help="measure spec section 8 and update docs/twin.md")
    ap.add_argument("--doc", default="docs/twin.md", help="file whose calibration block is replaced")
    ap.add_argument("--data", default="data", help="folder with the committed evaluation references")
    args = ap.parse_args(argv)
    if args.param_table:
        print(param_table_markdown())
    if args.calibration_table:
        table = calibration_table_markdown(args.data)
        print(table)
        write_block(args.doc, "calibration", table)
        write_block(args.doc, "params", param_table_markdown())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
