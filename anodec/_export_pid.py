"""JSON and C99 export of a :class:`~anodec.controllers.PID` (what :func:`anodec.export` writes for one),
and of a :class:`~anodec.feedforward.FeedforwardPI`: its PI plus the plans made for given references.

The robust recipe can keep its tuned PI start; the board then runs that PID. The C file has the
same two entry points as a neural controller's (``anodec_controller_reset``, ``anodec_controller_step``),
so the code that calls it does not change with the kind of controller, and it computes what
:class:`~anodec.controllers.PIDRuntime` computes, operation for operation in double precision:

``e = r - phi``; with ``kd != 0`` and a previous sample, ``d += alpha (-(phi - phi_prev) / dt - d)``,
``alpha = dt / (derivative_filter + dt)``; ``v = ff r + kp e + ki I + kd d``; ``u = clip(v, u_min, u_max)``;
then ``I += e dt`` unless anti-windup is on and ``v`` is beyond a bound with ``e`` pushing further.

With plans (a :class:`~anodec.feedforward.FeedforwardPI`), the C has one more entry point,
``anodec_controller_set_plan(&s, u_ff, n)`` (after ``reset``, before the trial; the exported plans are
``anodec_plan_<i>`` arrays), and ``v`` starts with ``u_ff[min(k, n - 1)]`` at sample ``k``
(0 without a plan), as :class:`~anodec.feedforward.FeedforwardRuntime` computes.
"""

from __future__ import annotations

from typing import Any, Mapping

from .controllers import PID

__all__ = ["pid_json_dict", "pid_c_sources"]

_PREVIEW_STEP = ("v = u_ff + kp * e + ki * integral with u_ff = (u_max - u_min) * (w[0] + w[1] s_0 + w[2] s_0^2 + w[3] s_0^3 "
                 "+ sum_j w[4 + j] s_j), s_j = (window[j] - (band[0] + band[1]) / 2) / ((band[1] - band[0]) / 2), window: the "
                 "reference at this sample and the next horizon - 1 (the last value held past the trajectory's end; "
                 "anodec_controller_step holds the present reference over the window), then as for the PID")
_PLAN_STEP = ("with a plan u_ff of n samples set after reset: v = u_ff[min(k, n - 1)] + kp * e + ki * integral at sample k "
              "(k from 0 at reset; no plan: the PI alone), then as for the PID; the plans are made on the host, per reference, "
              "through the design's model ensemble (anodec.feedforward)")

_STEP = ("e = reference - phi; if kd != 0 and a previous phi exists: derivative += dt / (derivative_filter + dt) * "
         "(-(phi - phi_prev) / dt - derivative); v = feedforward * reference + kp * e + ki * integral + kd * derivative; "
         "u = min(max(v, u_min), u_max); unless anti_windup and ((v > u_max and e > 0) or (v < u_min and e < 0)): "
         "integral += e * dt; integral = derivative = 0 and no previous phi at reset")


def _gains(pid: PID) -> dict[str, Any]:
    return {"kp": float(pid.kp), "ki": float(pid.ki), "kd": float(pid.kd), "feedforward": float(pid.feedforward),
            "derivative_filter": float(pid.derivative_filter), "anti_windup": bool(pid.anti_windup)}


def pid_json_dict(pid: PID, dt: float, ranges: Mapping, provenance: Mapping, *, fmt: str, version: int,
                  plans: Mapping[str, tuple[Any, Any]] | None = None, preview: Any = None) -> dict:
    """The JSON export of ``pid`` (the neural controller's layout, with ``gains`` for the weights).

    ``plans`` (a :class:`~anodec.feedforward.FeedforwardPI`'s): ``{name: (reference, u_ff)}``, written as
    ``plans[name] = {"reference": [...], "u_ff": [...], "c_array": "anodec_plan_<i>"}``.
    """
    doc = {
        "format": fmt,
        "format_version": version,
        "class": "FeedforwardPI" if plans is not None else "PreviewPI" if preview is not None else "PID",
        "dt": float(dt),
        "ranges": dict(ranges),
        "gains": _gains(pid),
        "step": _STEP + ("; " + _PLAN_STEP if plans is not None else "; " + _PREVIEW_STEP if preview is not None else ""),
        "provenance": dict(provenance),
    }
    if preview is not None:
        doc["preview"] = {"weights": [float(w) for w in preview.weights], "horizon": int(preview.horizon),
                          "band": [float(b) for b in preview.band]}
    if plans is not None:
        doc["plans"] = {name: {"reference": [float(v) for v in ref], "u_ff": [float(v) for v in u_ff], "c_array": f"anodec_plan_{i}"}
                        for i, (name, (ref, u_ff)) in enumerate(plans.items())}
    return doc


def pid_c_sources(pid: PID, dt: float, ranges: Mapping, provenance: Mapping, g,
                  plans: Mapping[str, tuple[Any, Any]] | None = None, preview: Any = None) -> tuple[str, str]:
    """Header and source of the C99 PID; ``g`` prints a double literal (``%.17g``); ``plans`` as :func:`pid_json_dict`'s."""
    prov = "; ".join(f"{k}={v}" for k, v in provenance.items() if v is not None) or "none recorded"
    range_macros = "".join(f"#define ANODEC_{key.upper()} {g(ranges[key])}\n" for key in ("phi_min", "phi_max") if ranges.get(key) is not None)
    if preview is not None:
        state = ("typedef struct { double integral; double derivative; double last_phi; int has_last;\n"
                 "                 const double *window; int held; } anodec_controller_state;\n")
        plan_decls = ""
    elif plans is None:
        state = "typedef struct { double integral; double derivative; double last_phi; int has_last; } anodec_controller_state;\n"
        plan_decls = ""
    else:
        state = ("typedef struct { double integral; double derivative; double last_phi; int has_last;\n"
                 "                 const double *plan; int plan_length; int k; } anodec_controller_state;\n")
        plan_decls = ("\n/* Set the trial's feedforward plan after reset, before the first step (n samples; the last is held). */\n"
                      "void anodec_controller_set_plan(anodec_controller_state *s, const double *u_ff, int n);\n\n"
                      + "".join(f"/* plan {i}: {name} */\n#define ANODEC_PLAN_{i}_LENGTH {len(u_ff)}\n"
                                f"extern const double anodec_plan_{i}[ANODEC_PLAN_{i}_LENGTH];\n"
                                for i, (name, (_, u_ff)) in enumerate(plans.items())))
    if preview is not None:
        plan_decls = (f"\n#define ANODEC_PREVIEW_H {int(preview.horizon)}\n"
                      "/* window[0 .. ANODEC_PREVIEW_H - 1]: the reference now and at the next samples (hold the last value\n"
                      " * past the trajectory's end); anodec_controller_step holds the present reference over the window. */\n"
                      "double anodec_controller_step_preview(anodec_controller_state *s, double phi, const double *window);\n")
    kind = ("PI controller with a reference feedforward plan" if plans is not None
            else "PI controller with a reference preview" if preview is not None else "PID controller")
    header = f"""/* ANODEC {kind}, generated by anodec.export. C99, no dependencies.
 * Provenance: {prov}.
 *
 * Call anodec_controller_reset() at the start of a trial, then every ANODEC_DT seconds
 * u = anodec_controller_step(&s, phi, reference) with the angle measured now; apply u until
 * the next call. u lies in [ANODEC_U_MIN, ANODEC_U_MAX]. A NaN phi or reference gives a NaN u:
 * check your measurements (isfinite) and stop safely before calling.
 */
#ifndef ANODEC_CONTROLLER_H
#define ANODEC_CONTROLLER_H

#ifdef __cplusplus
extern "C" {{
#endif

#define ANODEC_PID 1
{"#define ANODEC_FEEDFORWARD 1" + chr(10) if plans is not None else ""}#define ANODEC_DT {g(dt)}
#define ANODEC_U_MIN {g(pid.u_min)}
#define ANODEC_U_MAX {g(pid.u_max)}
{range_macros}
{state}
void anodec_controller_reset(anodec_controller_state *s);
double anodec_controller_step(anodec_controller_state *s, double phi, double reference);
{plan_decls}
#ifdef __cplusplus
}}
#endif

#endif /* ANODEC_CONTROLLER_H */
"""
    derivative = ""
    if pid.kd != 0.0:
        derivative = """    if (s->has_last) {
        double raw = -(phi - s->last_phi) / ANODEC_DT;
        double alpha = ANODEC_DT / (ANODEC_TF + ANODEC_DT);
        s->derivative += alpha * (raw - s->derivative);
    }
"""
    windup = ("    if (!((v > ANODEC_U_MAX && error > 0.0) || (v < ANODEC_U_MIN && error < 0.0))) {\n"
              "        s->integral += error * ANODEC_DT;\n    }\n") if pid.anti_windup else "    s->integral += error * ANODEC_DT;\n"
    body = ("    v = ANODEC_FF * reference + ANODEC_KP * error + ANODEC_KI * s->integral + ANODEC_KD * s->derivative;\n")
    plan_reset = plan_defs = ""
    if plans is not None:
        plan_reset = "    s->plan = 0;\n    s->plan_length = 0;\n    s->k = 0;\n"
        # the runtime's order of operations: (u_ff + kp e) + ki I
        body = ("    v = 0.0;\n    if (s->plan_length > 0) {\n        v = s->plan[s->k < s->plan_length ? s->k : s->plan_length - 1];\n"
                "    }\n    s->k += 1;\n    v = v + ANODEC_KP * error + ANODEC_KI * s->integral;\n")
        arrays = "".join(f"const double anodec_plan_{i}[ANODEC_PLAN_{i}_LENGTH] = {{" + ", ".join(g(v) for v in u_ff) + "};\n"
                         for i, (_, (_, u_ff)) in enumerate(plans.items()))
        plan_defs = f"""
{arrays}
void anodec_controller_set_plan(anodec_controller_state *s, const double *u_ff, int n)
{{
    s->plan = u_ff;
    s->plan_length = n > 0 ? n : 0;
    s->k = 0;
}}
"""
    if preview is not None:
        w = [float(v) for v in preview.weights]
        mid, half = 0.5 * (preview.band[0] + preview.band[1]), 0.5 * (preview.band[1] - preview.band[0])
        span = float(pid.u_max) - float(pid.u_min)
        body = ("    v = anodec_preview_ff(s->window, s->held, reference) + ANODEC_KP * error + ANODEC_KI * s->integral;\n")
        plan_defs = f"""
static const double anodec_w[{len(w)}] = {{{", ".join(g(v) for v in w)}}};

/* u_ff from the window (held: the present reference over it) */
static double anodec_preview_ff(const double *window, int held, double reference)
{{
    double s0 = ((held ? reference : window[0]) - {g(mid)}) / {g(half)};
    double acc = anodec_w[0] + anodec_w[1] * s0 + anodec_w[2] * (s0 * s0) + anodec_w[3] * (s0 * s0 * s0);
    int j;
    for (j = 0; j < ANODEC_PREVIEW_H; j++) {{
        acc += anodec_w[4 + j] * (held ? s0 : (window[j] - {g(mid)}) / {g(half)});
    }}
    return {g(span)} * acc;
}}

double anodec_controller_step_preview(anodec_controller_state *s, double phi, const double *window)
{{
    double u;
    s->window = window;
    s->held = 0;
    u = anodec_controller_step(s, phi, window[0]);
    s->held = 1;
    return u;
}}
"""
        plan_reset = "    s->window = 0;\n    s->held = 1;\n"
    source = f"""/* ANODEC {kind}, generated by anodec.export (see anodec_controller.h). */
#include "anodec_controller.h"

#define ANODEC_KP {g(pid.kp)}
#define ANODEC_KI {g(pid.ki)}
#define ANODEC_KD {g(pid.kd)}
#define ANODEC_FF {g(pid.feedforward)}
#define ANODEC_TF {g(pid.derivative_filter)}

void anodec_controller_reset(anodec_controller_state *s)
{{
    s->integral = 0.0;
    s->derivative = 0.0;
    s->last_phi = 0.0;
    s->has_last = 0;
{plan_reset}}}
{plan_defs}
double anodec_controller_step(anodec_controller_state *s, double phi, double reference)
{{
    double error = reference - phi, v, u;
{derivative}    s->last_phi = phi;
    s->has_last = 1;
{body}    u = v;
    if (u < ANODEC_U_MIN) {{
        u = ANODEC_U_MIN;
    }}
    if (u > ANODEC_U_MAX) {{
        u = ANODEC_U_MAX;
    }}
{windup}    return u;
}}
"""
    return header, source
