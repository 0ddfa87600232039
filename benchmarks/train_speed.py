"""Training-step speed: torchdiffeq reference vs fused kernels vs JAX, one thread.

One *step* = forward rollout + loss + backward + global-norm clip (1.0) + Adam.

* **M (model step):** batch 5 x 500 RK4 steps, L = 9, MSE over all points.
* **C (controller step):** 50 constant references x 500 steps, closed loop with
  the frozen model, Lc = 5, ``u = 6 tanh(.)`` (u in [-6, 6]), MSE tracking
  loss + 4e-4 ||theta_c||_2.

All implementations use the same data, the 3/8-rule RK4 and linear
interpolation of u / ref at the stage times. Threads are pinned to 1
everywhere (``torch.set_num_threads(1)``, XLA single-threaded Eigen, numba
kernels with one thread, and ``os.sched_setaffinity`` to one core).

Usage::

    python benchmarks/train_speed.py [--quick] [--json out.json] [--dtype f32|f64|both]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

# Single-thread everything before the numerical libraries load.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")
# No background compile process: it would inherit the pinned core below and compete with the timed steps.
os.environ.setdefault("ANODEC_KERNEL_PREFETCH", "0")
try:
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
except (AttributeError, OSError):  # not Linux
    pass

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from anodec import integration, kernels  # noqa: E402

torch.set_num_threads(1)

DT = 0.01
L, LC = 9, 5
U_MIN, U_MAX = -6.0, 6.0
LAMBDA = 4e-4
PAPER_M_STEPS, PAPER_C_STEPS = 50_000, 12_000


# --------------------------------------------------------------------------
# problem data (shared by all implementations)
# --------------------------------------------------------------------------
def make_problem(seed: int = 0) -> dict:
    """Random but well-scaled parameters and data (float64 numpy)."""
    rng = np.random.default_rng(seed)
    n = 500
    t = np.arange(n) * DT
    # smooth probing-like inputs: sums of a few sines in [-6, 6]
    u = np.zeros((5, n))
    for b in range(5):
        for _ in range(3):
            u[b] += 2.0 * np.sin(2 * np.pi * rng.uniform(0.2, 2.0) * t + rng.uniform(0, 2 * np.pi))
    y = 0.3 * np.tanh(np.cumsum(u, axis=1) * DT)
    ref = np.repeat(rng.uniform(-0.6, 0.6, size=(50, 1)), n, axis=1)
    return dict(
        mA1=rng.normal(0, 0.3, (L, L + 1)), mb1=rng.normal(0, 0.1, L), mA2=rng.normal(0, 0.3, (1, L)),
        mb2=np.zeros(1), cA1=rng.normal(0, 0.3, (LC, LC + 2)), cb1=rng.normal(0, 0.1, LC),
        cA2=rng.normal(0, 0.3, (1, LC)), cb2=np.zeros(1), u=u, y=y, ref=ref,
    )


def _min_med_ms(step, n: int, warm: int) -> tuple[float, float]:
    """Minimum and median of per-step process CPU time in ms (warm-up excluded).

    The minimum is the headline number: on a shared machine, other processes
    only ever add time (the median is kept in the JSON).
    """
    for _ in range(warm):
        step()
    ts = []
    for _ in range(n):
        t0 = time.process_time()
        step()
        ts.append(time.process_time() - t0)
    ts = np.array(ts) * 1e3
    return float(ts.min()), float(np.median(ts))


# --------------------------------------------------------------------------
# torch paths (fast kernels or torchdiffeq reference)
# --------------------------------------------------------------------------
def torch_steps(P: dict, dtype: torch.dtype, fast: bool):
    """Build (model_step, controller_step) closures for a torch implementation."""
    T = {k: torch.tensor(v, dtype=dtype) for k, v in P.items()}
    cp = [T[k].clone().requires_grad_() for k in ("cA1", "cb1", "cA2", "cb2")]
    frozen = [T[k] for k in ("mA1", "mb1", "mA2", "mb2")]
    croll = kernels.closed_loop_rollout if fast else integration.closed_loop_rollout_torchdiffeq
    u, y, ref = T["u"], T["y"], T["ref"]

    def closed_loop_loss():
        phi, _ = croll(*frozen, *cp, ref, DT, U_MIN, U_MAX)
        theta = torch.cat([p.reshape(-1) for p in cp])
        return torch.mean((phi - ref) ** 2) + LAMBDA * torch.linalg.vector_norm(theta)

    if fast:  # exactly as anodec.training: fit_model's step, and fit_controller's Adam and clip
        from anodec import training
        from anodec.models import NeuralODEModel

        model = NeuralODEModel(L, dtype=dtype)
        with torch.no_grad():
            for name, k in (("A1", "mA1"), ("b1", "mb1"), ("A2", "mA2"), ("b2", "mb2")):
                getattr(model, name).copy_(T[k].reshape(getattr(model, name).shape))
        model_step = training._model_step_fn(model, u, y, DT, "fast", "linear", None, 1e-3, 1.0)
        adam_c = training._Adam(cp, 1e-3, 1.0)

        def controller_step():
            return training._adam_step(adam_c, cp, closed_loop_loss)
    else:  # the reference: autograd through torchdiffeq, clip_grad_norm_ and torch.optim.Adam
        mp = [T[k].clone().requires_grad_() for k in ("mA1", "mb1", "mA2", "mb2")]
        optm = torch.optim.Adam(mp, lr=1e-3)
        optc = torch.optim.Adam(cp, lr=1e-3)
        mroll = integration.model_rollout_torchdiffeq

        def model_step():
            optm.zero_grad(set_to_none=True)
            loss = torch.mean((mroll(*mp, u, DT) - y) ** 2)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(mp, 1.0)
            optm.step()
            return loss

        def controller_step():
            optc.zero_grad(set_to_none=True)
            loss = closed_loop_loss()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(cp, 1.0)
            optc.step()
            return loss

    return model_step, controller_step


# --------------------------------------------------------------------------
# JAX: jit + lax.scan + optax (same tableau, same interpolation)
# --------------------------------------------------------------------------
def jax_steps(P: dict, f64: bool):
    """Build (model_step, controller_step, compile_s) for JAX, or None without jax."""
    try:
        import jax
        import optax
    except ImportError:
        return None
    jax.config.update("jax_enable_x64", f64)
    import jax.numpy as jnp

    dt_ = jnp.float64 if f64 else jnp.float32
    J = {k: jnp.asarray(v, dtype=dt_) for k, v in P.items()}
    fr = jnp.asarray([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0], dtype=dt_)

    def rk4_scan(f, x0, sig):
        """3/8 rule over the grid; sig (N, B) linearly interpolated at stage times."""
        s0, s1 = sig[:-1], sig[1:]

        def body(x, ss):
            a, b = ss
            w = [(1 - c) * a + c * b for c in fr]
            k1 = f(x, w[0])
            k2 = f(x + DT * k1 / 3.0, w[1])
            k3 = f(x + DT * (k2 - k1 / 3.0), w[2])
            k4 = f(x + DT * (k1 - k2 + k3), w[3])
            xn = x + (k1 + 3.0 * (k2 + k3) + k4) * DT * 0.125
            return xn, xn

        _, xs = jax.lax.scan(body, x0, (s0, s1))
        return jnp.concatenate([x0[None], xs], axis=0)  # (N, B, n)

    def model_loss(p, u, y):
        A1, b1, A2, b2 = p

        def f(x, uu):
            return jnp.tanh(x @ A1[:, :L].T + uu[:, None] * A1[:, L] + b1)

        xs = rk4_scan(f, jnp.zeros((u.shape[0], L), dt_), u.T)
        phi = (xs @ A2.T)[..., 0] + b2[0]
        return jnp.mean((phi - y.T) ** 2)

    def cl_loss(c, m, ref):
        A1, b1, A2, b2 = m
        cA1, cb1, cA2, cb2 = c

        def outs(x):
            phi = x[:, :L] @ A2[0] + b2[0]
            u = (U_MAX - U_MIN) * (0.5 * jnp.tanh(x[:, L:] @ cA2[0] + cb2[0]) + 0.5) + U_MIN
            return phi, u

        def f(x, r):
            phi, u = outs(x)
            dm = jnp.tanh(x[:, :L] @ A1[:, :L].T + u[:, None] * A1[:, L] + b1)
            dc = x[:, L:] @ cA1[:, :LC].T + phi[:, None] * cA1[:, LC] + r[:, None] * cA1[:, LC + 1] + cb1
            return jnp.concatenate([dm, dc], axis=1)

        xs = rk4_scan(f, jnp.zeros((ref.shape[0], L + LC), dt_), ref.T)
        phi = xs[..., :L] @ A2[0] + b2[0]
        theta = jnp.concatenate([t.reshape(-1) for t in c])
        return jnp.mean((phi - ref.T) ** 2) + LAMBDA * jnp.linalg.norm(theta)

    tx = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(1e-3))
    mp = tuple(J[k] for k in ("mA1", "mb1", "mA2", "mb2"))
    cp = tuple(J[k] for k in ("cA1", "cb1", "cA2", "cb2"))

    @jax.jit
    def mstep(p, s, u, y):
        loss, g = jax.value_and_grad(model_loss)(p, u, y)
        upd, s = tx.update(g, s, p)
        return optax.apply_updates(p, upd), s, loss

    @jax.jit
    def cstep(c, s, m, ref):
        loss, g = jax.value_and_grad(cl_loss)(c, m, ref)
        upd, s = tx.update(g, s, c)
        return optax.apply_updates(c, upd), s, loss

    state = {"m": (mp, tx.init(mp)), "c": (cp, tx.init(cp))}
    t0 = time.perf_counter()
    jax.block_until_ready(mstep(*state["m"], J["u"], J["y"]))
    jax.block_until_ready(cstep(*state["c"], mp, J["ref"]))
    compile_s = time.perf_counter() - t0

    def model_step():
        p, s, loss = mstep(*state["m"], J["u"], J["y"])
        state["m"] = (p, s)
        loss.block_until_ready()

    def controller_step():
        c, s, loss = cstep(*state["c"], mp, J["ref"])
        state["c"] = (c, s)
        loss.block_until_ready()

    return model_step, controller_step, compile_s


# --------------------------------------------------------------------------
# first call: compile from an empty numba cache, in a fresh process
# --------------------------------------------------------------------------
_COLD = r"""
import sys, time
import numpy as np, torch
torch.set_num_threads(1)
sys.path.insert(0, sys.argv[2])
import train_speed as ts
P = ts.make_problem()
td = torch.float32 if sys.argv[1] == "f32" else torch.float64
fm, fc = ts.torch_steps(P, td, fast=True)
t0 = time.perf_counter(); fm(); t1 = time.perf_counter(); fc(); t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def cold_first_call(dname: str) -> tuple[float, float]:
    """Seconds of the first model step and the first controller step with an empty numba cache.

    Runs in a subprocess with a fresh ``NUMBA_CACHE_DIR`` and the background
    prefetch of the closed-loop kernels switched off, so each number is the
    full compile of the kernels that step uses (model: forward + backward at
    8 lanes; controller: forward + backward at 64 lanes).
    """
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory(prefix="anodec-numba-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, ANODEC_KERNEL_PREFETCH="0")
        out = subprocess.run([sys.executable, "-c", _COLD, dname, os.path.dirname(os.path.abspath(__file__))],
                             env=env, check=True, capture_output=True, text=True)
    m, c = (float(x) for x in out.stdout.split())
    return m, c


def run(quick: bool, dtypes: list[str]) -> dict:
    P = make_problem()
    n, warm = (20, 3) if quick else (40, 5)
    n_ref, warm_ref = (3, 1) if quick else (20, 2)
    out = {"machine": machine_info(), "threads": 1, "n": n, "results": []}
    for dname in dtypes:
        td = torch.float32 if dname == "f32" else torch.float64
        cold_m, cold_c = cold_first_call(dname)
        t0 = time.perf_counter()
        kernels.warmup([np.float32 if dname == "f32" else np.float64])
        first_call = time.perf_counter() - t0
        rows = []
        fm, fc = torch_steps(P, td, fast=True)
        rows.append(("fast (numba kernels)", _min_med_ms(fm, n, warm), _min_med_ms(fc, n, warm), first_call,
                     cold_m + cold_c))
        rm, rc = torch_steps(P, td, fast=False)
        rows.append(("torchdiffeq reference", _min_med_ms(rm, n_ref, warm_ref), _min_med_ms(rc, n_ref, warm_ref),
                     0.0, 0.0))
        js = jax_steps(P, f64=(dname == "f64"))
        if js is not None:
            jm, jc, jcomp = js
            rows.append(("JAX jit+scan+optax", _min_med_ms(jm, n, warm), _min_med_ms(jc, n, warm), jcomp, jcomp))
        fast_m, fast_c = rows[0][1][0], rows[0][2][0]
        for name, (m, m_med), (c, c_med), comp, cold in rows:
            proj = (PAPER_M_STEPS * m + PAPER_C_STEPS * c) / 1e3 / 60.0
            out["results"].append(dict(
                dtype=dname, impl=name, model_ms=m, model_median_ms=m_med, controller_ms=c, controller_median_ms=c_med,
                model_x=m / fast_m, controller_x=c / fast_c, paper_min_per_setup=proj, first_call_s=comp,
                cold_first_call_s=cold))
        out["results"][-len(rows)]["cold_model_s"] = cold_m
        out["results"][-len(rows)]["cold_controller_s"] = cold_c
    return out


def machine_info() -> dict:
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor()
    import numba

    info = dict(cpu=cpu, cores=os.cpu_count(), python=platform.python_version(), torch=torch.__version__,
                numpy=np.__version__, numba=numba.__version__)
    try:
        import jax
        import optax

        info.update(jax=jax.__version__, optax=optax.__version__)
    except ImportError:
        pass
    return info


def table(res: dict) -> str:
    lines = ["| dtype | implementation | M ms/step | C ms/step | M vs fast | C vs fast | paper scale min/setup "
             "| first call s (cached) | first call s (cold cache) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in res["results"]:
        cold = f"{r['cold_first_call_s']:.1f}"
        if "cold_model_s" in r:
            cold += f" (M {r['cold_model_s']:.1f} + C {r['cold_controller_s']:.1f})"
        lines.append(f"| {r['dtype']} | {r['impl']} | {r['model_ms']:.2f} | {r['controller_ms']:.2f} | "
                     f"{r['model_x']:.1f}x | {r['controller_x']:.1f}x | {r['paper_min_per_setup']:.1f} | "
                     f"{r['first_call_s']:.1f} | {cold} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (< 60 s)")
    ap.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    ap.add_argument("--dtype", choices=["f32", "f64", "both"], default="both")
    ap.add_argument("--markdown", metavar="PATH", help="also write machine, load and table as Markdown (the README block)")
    a = ap.parse_args(argv)
    load_before = os.getloadavg()[0]
    dtypes = ["f32", "f64"] if a.dtype == "both" else [a.dtype]
    res = run(a.quick, dtypes)
    print("machine:", json.dumps(res["machine"]))
    print(f"1 thread everywhere; minimum of n={res['n']} steps (process CPU time); "
          f"paper scale = {PAPER_M_STEPS} M + {PAPER_C_STEPS} C steps\n")
    print(table(res))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)
    if a.markdown:
        m = res["machine"]
        versions = ", ".join(f"{k} {v}" for k, v in m.items() if k not in ("cpu", "cores"))
        flags = (" --quick" if a.quick else "") + (f" --dtype {a.dtype}" if a.dtype != "both" else "")
        text = (f"Measured by `python benchmarks/train_speed.py{flags} --markdown {a.markdown}` "
                f"on {m['cpu']} ({m['cores']} cores; load average {load_before:.1f} before, "
                f"{os.getloadavg()[0]:.1f} after), {versions}. One thread everywhere, process pinned to one core, "
                f"minimum of n={res['n']} optimizer steps (process CPU time; the JSON has medians too). \"M\": model step, batch 5 x 500 RK4 "
                f"steps; \"C\": controller step, 50 references x 500 steps in closed loop. \"paper scale\": "
                f"{PAPER_M_STEPS:,} M + {PAPER_C_STEPS:,} C steps, minutes per setup.\n\n" + table(res) + "\n")
        with open(a.markdown, "w") as f:
            f.write(text)


if __name__ == "__main__":
    main()
