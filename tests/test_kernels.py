"""Parity of the fused RK4 kernels with the torchdiffeq reference (forward and gradients)."""

from __future__ import annotations

import ast
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from anodec import kernels as K
from anodec._engine import _blocks, _compiler, closed_loop, entries, model
from anodec.controllers import pi_controller
from anodec.integration import closed_loop_rollout_torchdiffeq, model_rollout_torchdiffeq, simulate_closed_loop
from anodec.models import NeuralODEModel

DT = 0.01
# relative tolerance on each gradient tensor (norm-wise) and on the outputs
TOL = {torch.float32: 1e-5, torch.float64: 1e-10}


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm().clamp_min(1e-300))


def assert_grads_close(gf, gr, dtype, tol: float | None = None) -> None:
    """Each fast-kernel gradient has the reference's shape and dtype and lies within ``tol`` (default TOL) of it."""
    tol = TOL[dtype] if tol is None else tol
    for a, b in zip(gf, gr):
        assert a.shape == b.shape and a.dtype == dtype
        assert _rel(a, b) <= tol, (_rel(a, b), a.shape)


def _model_params(L: int, dtype, g):
    return [
        (torch.randn(L, L + 1, generator=g, dtype=dtype) * 0.4).requires_grad_(),
        (torch.randn(L, generator=g, dtype=dtype) * 0.2).requires_grad_(),
        (torch.randn(1, L, generator=g, dtype=dtype) * 0.4).requires_grad_(),
        (torch.randn(1, generator=g, dtype=dtype) * 0.2).requires_grad_(),
    ]


def _ctrl_params(Lc: int, dtype, g):
    return [
        (torch.randn(Lc, Lc + 2, generator=g, dtype=dtype) * 0.4).requires_grad_(),
        (torch.randn(Lc, generator=g, dtype=dtype) * 0.2).requires_grad_(),
        (torch.randn(1, Lc, generator=g, dtype=dtype) * 0.4).requires_grad_(),
        (torch.randn(1, generator=g, dtype=dtype) * 0.2).requires_grad_(),
    ]


def _smooth(B: int, N: int, dtype, g, scale=2.0):
    """Random smooth signals (sums of sines), like the probing inputs."""
    t = torch.arange(N, dtype=torch.float64) * DT
    f = torch.rand(B, 3, 1, generator=g, dtype=torch.float64) * 2 + 0.2
    ph = torch.rand(B, 3, 1, generator=g, dtype=torch.float64) * 6.3
    return (scale * torch.sin(2 * np.pi * f * t + ph).sum(1)).to(dtype)


def _model_case(dtype, L=9, B=5, N=60, seed=0):
    g = torch.Generator().manual_seed(seed)
    ps = _model_params(L, dtype, g)
    u = _smooth(B, N, dtype, g).requires_grad_()
    y = _smooth(B, N, dtype, g, 0.3)
    out = []
    for f in (K.model_rollout, model_rollout_torchdiffeq):
        phi = f(*ps, u, DT)
        loss = ((phi - y) ** 2).mean()
        out.append((phi.detach(), torch.autograd.grad(loss, [*ps, u])))
    return out


def _cl_case(dtype, L=9, Lc=5, B=11, N=60, seed=1, model_grad=True, ramp=True):
    g = torch.Generator().manual_seed(seed)
    mp = _model_params(L, dtype, g)
    if not model_grad:
        mp = [p.detach() for p in mp]
    cp = _ctrl_params(Lc, dtype, g)
    ref = (torch.rand(B, 1, generator=g, dtype=dtype) - 0.5).expand(B, N).contiguous()
    if ramp:  # exercise the interpolation of a time-varying reference
        ref = ref + 0.2 * _smooth(B, N, dtype, g, 0.5)
    ref.requires_grad_()
    wrt = ([*mp] if model_grad else []) + [*cp, ref]
    out = []
    for f in (K.closed_loop_rollout, closed_loop_rollout_torchdiffeq):
        phi, u = f(*mp, *cp, ref, DT, -6.0, 6.0)
        loss = ((phi - ref) ** 2).mean() + 1e-3 * (u ** 2).mean()
        out.append((phi.detach(), u.detach(), torch.autograd.grad(loss, wrt)))
    return out


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_model_parity(dtype):
    (pf, gf), (pr, gr) = _model_case(dtype)
    assert pf.dtype == dtype and pf.shape == pr.shape
    assert _rel(pf, pr) <= TOL[dtype]
    assert_grads_close(gf, gr, dtype)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("model_grad", [True, False])
def test_closed_loop_parity(dtype, model_grad):
    (pf, uf, gf), (pr, ur, gr) = _cl_case(dtype, model_grad=model_grad)
    assert _rel(pf, pr) <= TOL[dtype]
    assert _rel(uf, ur) <= TOL[dtype]
    assert_grads_close(gf, gr, dtype)


def test_paper_shapes_f64():
    """Paper sizes: model 5 x 500, closed loop 50 x 500 with constant references."""
    (pf, gf), (pr, gr) = _model_case(torch.float64, B=5, N=500, seed=3)
    assert _rel(pf, pr) <= 1e-10
    assert max(_rel(a, b) for a, b in zip(gf, gr)) <= 1e-10
    (pf, uf, gf), (pr, ur, gr) = _cl_case(torch.float64, B=50, N=500, seed=4, model_grad=False, ramp=False)
    assert _rel(pf, pr) <= 1e-10 and _rel(uf, ur) <= 1e-10
    assert max(_rel(a, b) for a, b in zip(gf, gr)) <= 1e-10


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fixed_width_entries_match_runtime_width(dtype, monkeypatch):
    """The lane-width-specialised entries (8 and 64 lanes) match the runtime-width ones."""
    assert K._layout(5) == (1, 8) and K._layout(50) == (1, 64) and K._layout(20) == (3, 8)
    fixed = (_model_case(dtype, B=5, N=200, seed=5), _cl_case(dtype, B=50, N=200, seed=6))
    monkeypatch.setattr(entries, "_FIXED_WIDTHS", ())  # the numba side reads them in its own module
    monkeypatch.setattr(entries, "_ENTRIES", {})
    generic = (_model_case(dtype, B=5, N=200, seed=5), _cl_case(dtype, B=50, N=200, seed=6))
    tol = {torch.float32: 1e-6, torch.float64: 1e-13}[dtype]
    (pf, gf), _ = fixed[0]
    (pg, gg), _ = generic[0]
    assert _rel(pf, pg) <= tol and max(_rel(a, b) for a, b in zip(gf, gg)) <= tol
    (pf, uf, gf), _ = fixed[1]
    (pg, ug, gg), _ = generic[1]
    assert _rel(pf, pg) <= tol and _rel(uf, ug) <= tol
    assert max(_rel(a, b) for a, b in zip(gf, gg)) <= tol


def test_model_output_at_t0_and_shapes():
    g = torch.Generator().manual_seed(5)
    ps = _model_params(4, torch.float64, g)
    u = _smooth(3, 7, torch.float64, g)
    phi = K.model_rollout(*ps, u, DT)
    assert phi.shape == (3, 7)
    assert torch.allclose(phi[:, 0], ps[3].detach().expand(3))


def test_gradients_none_without_requires_grad():
    g = torch.Generator().manual_seed(6)
    mp = [p.detach() for p in _model_params(3, torch.float64, g)]
    cp = _ctrl_params(2, torch.float64, g)
    ref = torch.full((2, 9), 0.3, dtype=torch.float64)
    phi, u = K.closed_loop_rollout(*mp, *cp, ref, DT, -1.0, 2.0)
    phi.sum().backward()
    assert all(p.grad is not None for p in cp)
    assert u.min() >= -1.0 and u.max() <= 2.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_threads_bit_identical_to_single_thread(dtype):
    """The chunking does not depend on the thread count, so 2 threads give the same bits as 1."""
    def cases():
        return (_model_case(dtype, B=13, N=40), _model_case(dtype, B=130, N=30),
                _cl_case(dtype, B=20, N=40), _cl_case(dtype, B=150, N=30))

    assert K._layout(13)[0] == 2 and K._layout(130)[0] == 3 and K._layout(150)[0] == 3
    one = cases()
    K.set_num_threads(2)
    try:
        two = cases()
    finally:
        K.set_num_threads(1)
    for a, b in zip(one, two):
        fa, fb = a[0], b[0]  # the fast kernels' outputs and gradients
        for x, y in zip(fa[:-1], fb[:-1]):
            assert torch.equal(x, y)
        for x, y in zip(fa[-1], fb[-1]):
            assert torch.equal(x, y)


def test_repeated_forward_before_backward():
    """Two live graphs must not share pooled buffers."""
    g = torch.Generator().manual_seed(7)
    ps = _model_params(4, torch.float64, g)
    u1 = _smooth(3, 20, torch.float64, g)
    u2 = _smooth(3, 20, torch.float64, g)
    l1 = K.model_rollout(*ps, u1, DT).square().mean()
    l2 = K.model_rollout(*ps, u2, DT).square().mean()
    g2 = torch.autograd.grad(l2, ps)
    g1 = torch.autograd.grad(l1, ps)
    r1 = torch.autograd.grad(model_rollout_torchdiffeq(*ps, u1, DT).square().mean(), ps)
    r2 = torch.autograd.grad(model_rollout_torchdiffeq(*ps, u2, DT).square().mean(), ps)
    assert max(_rel(a, b) for a, b in zip(g1, r1)) < 1e-12
    assert max(_rel(a, b) for a, b in zip(g2, r2)) < 1e-12


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_tanh_accuracy(dtype):
    x = np.linspace(-30, 30, 200_001).astype(dtype)
    out = np.empty_like(x)
    K.tanh_kernel(x, out)
    ref = np.tanh(x.astype(np.float64))
    ulp = np.abs(out - ref) / np.spacing(np.abs(ref).astype(dtype)).astype(np.float64)
    assert ulp.max() <= 8
    assert out[0] == -1 and out[-1] == 1
    z = np.array([0.0, -0.0, 1e-30], dtype=dtype)
    K.tanh_kernel(z.copy(), z)
    assert z[0] == 0 and z[1] == 0 and z[2] == dtype(1e-30)


def test_fold_linear_rk4_matches_step():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 5))
    Bm = rng.normal(size=(5, 3))
    x = rng.normal(size=5)
    w = rng.normal(size=3)
    h = 0.01
    M, N = K.fold_linear_rk4(A, Bm, h)

    def f(v):
        return A @ v + Bm @ w

    k1 = f(x)
    k2 = f(x + h * k1 / 3)
    k3 = f(x + h * (k2 - k1 / 3))
    k4 = f(x + h * (k1 - k2 + k3))
    x1 = x + (k1 + 3 * (k2 + k3) + k4) * h * 0.125
    np.testing.assert_allclose(M @ x + N @ w, x1, rtol=1e-13, atol=1e-15)


def test_rejects_bad_input():
    g = torch.Generator().manual_seed(8)
    ps = _model_params(3, torch.float64, g)
    with pytest.raises(TypeError):
        K.model_rollout(*ps, torch.zeros(2, 5, dtype=torch.float32), DT)
    with pytest.raises(ValueError):
        K.model_rollout(*ps, torch.zeros(5, dtype=torch.float64), DT)


def test_cache_goes_to_user_folder_when_package_is_read_only(tmp_path, monkeypatch):
    import numba.core.config as nconfig

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(nconfig, "CACHE_DIR", nconfig.CACHE_DIR)
    # writable package folder: numba's default (next to the source) is kept
    assert _compiler._ensure_cache_dir() is None
    monkeypatch.setattr(_compiler, "_writable", lambda folder: False)
    folder = _compiler._ensure_cache_dir()
    assert folder == str(tmp_path / "anodec" / "numba")
    assert os.environ["NUMBA_CACHE_DIR"] == folder and nconfig.CACHE_DIR == folder
    # an explicit NUMBA_CACHE_DIR always wins
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert _compiler._ensure_cache_dir() is None


def test_writable_probe(tmp_path):
    assert _compiler._writable(str(tmp_path / "new" / "__pycache__"))
    (tmp_path / "file.txt").write_text("x")
    assert not _compiler._writable(str(tmp_path / "file.txt" / "__pycache__"))  # a file is in the way


def test_cache_stamp_covers_every_source_of_the_kernels(tmp_path):
    """numba stamps a cached function with its own file only; the engine's stamp covers every module the entry
    points are built from, so an edit of a helper in another file cannot leave a stale entry point in the cache."""
    folder = Path(_compiler.__file__).parent

    def engine_imports(name: str) -> set[str]:
        tree = ast.parse((folder / name).read_text())
        return {f"{n.module}.py" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.level == 1 and n.module}

    built_from, todo = set(), ["model.py", "closed_loop.py"]
    while todo:
        name = todo.pop()
        if name not in built_from:
            built_from.add(name)
            todo += sorted(engine_imports(name))
    assert built_from == set(_compiler.ENGINE_SOURCES)
    assert _compiler._ENGINE_STAMP is not None
    for fn in (entries._entry("mf", 8), entries._entry("cb", 64), _blocks._stage_input, _blocks.tanh_kernel):
        assert fn._cache._cache_file._source_stamp == _compiler._ENGINE_STAMP
    files = [tmp_path / name for name in _compiler.ENGINE_SOURCES]
    for f in files:
        f.write_text("x = 1\n")
    base = _compiler._sources_stamp(files)
    for f in files:  # an edit of any one of them changes the stamp
        f.write_text("x = 2\n")
        assert _compiler._sources_stamp(files) != base, f.name
        f.write_text("x = 1\n")
    assert _compiler._sources_stamp(files) == base
    assert _compiler._sources_stamp([tmp_path / "missing.py"]) is None


def _default_pipeline_makers():
    """The entry-point factories with numba's default pipeline (no SLP vectoriser), not cached."""
    jit = dict(_compiler._JIT, cache=False)
    return {"mf": lambda f: model._make_model_fwd(f, jit), "mb": lambda f: model._make_model_bwd(f, jit),
            "cf": lambda f: closed_loop._make_cl_fwd(f, False, jit), "cb": lambda f: closed_loop._make_cl_bwd(f, False, jit),
            "cfz": lambda f: closed_loop._make_cl_fwd(f, True, jit), "cbz": lambda f: closed_loop._make_cl_bwd(f, True, jit)}


def _slp_cases(dtype, closed_loop_kwargs):
    """Outputs and gradients of the entry points that use the SLP vectoriser: the model's and the closed loop's
    (8 and 64 lanes; the closed loop with every gradient, and with the controller's only, as
    ``fit_controller_ensemble`` and ``fit_controller`` train it: frozen model, references without gradient)."""
    g = torch.Generator().manual_seed(11)
    L, Lc, N = 9, 5, 150
    mp = [(0.4 * torch.randn(*s, generator=g, dtype=dtype)).requires_grad_() for s in ((L, L + 1), (L,), (1, L), (1,))]
    cp = [(0.4 * torch.randn(*s, generator=g, dtype=dtype)).requires_grad_() for s in ((Lc, Lc + 2), (Lc,), (1, Lc), (1,))]
    out = []
    for B in (5, 30):
        u = torch.randn(B, N, generator=g, dtype=dtype).requires_grad_()
        for hold in ("linear", "zoh"):
            phi = K.model_rollout(*mp, u, 0.01, hold=hold)
            out += [phi, *torch.autograd.grad((phi * torch.linspace(-1, 1, N, dtype=dtype)).sum(), [*mp, u])]
    frozen = [p.detach() for p in mp]
    for B, controller_only in ((50, False), (16, False), (16, True)):  # one 64-lane chunk; two 8-lane chunks
        ref = torch.rand(B, N, generator=g, dtype=dtype).requires_grad_(not controller_only)
        for kw in closed_loop_kwargs:
            kw = dict(kw)
            if kw.pop("feedthrough", False):
                kw["cD"] = (0.1 * torch.randn(1, 2, generator=g, dtype=dtype)).requires_grad_()
            m = frozen if controller_only else mp
            phi, u = K.closed_loop_rollout(*m, *cp, ref, 0.01, -1.3, 2.1, **kw)  # c1 = 1.7: products by c1 round
            ins = ([] if controller_only else [*mp, ref]) + [*cp] + ([kw["cD"]] if "cD" in kw else [])
            out += [phi, u, *torch.autograd.grad((phi * 1.3 + u * torch.linspace(-1, 1, N, dtype=dtype)).sum(), ins)]
    # the robust recipe's training: a PI start (anti-windup, feedthrough; as tuned, and perturbed) on a frozen
    # model, constant references, u in [-6, 6] (the vectorised code's reordered products showed only here)
    ref = (-0.4 + 0.8 * torch.rand(16, 1, generator=g, dtype=dtype)).expand(16, N).contiguous()
    for noise, hold in ((0.0, "linear"), (0.3, "linear"), (0.3, "zoh")):
        pi = pi_controller(2.0, 4.0, -6.0, 6.0, dtype=dtype, anti_windup=True, feedthrough=True)
        with torch.no_grad():
            for p in pi.parameters():
                p.add_(noise * torch.randn(p.shape, generator=g, dtype=dtype))
        pi.requires_grad_(True)
        phi, u = simulate_closed_loop(NeuralODEModel(9, seed=1, dtype=dtype).requires_grad_(False), pi, ref, dt=0.01,
                                      hold=hold)
        out += [phi, u, *torch.autograd.grad(((ref - phi) ** 2).mean(), list(pi.parameters()))]
    return [t.detach().numpy().copy() for t in out]


def _assert_slp_bits_equal_default(dtype, closed_loop_kwargs, monkeypatch):
    monkeypatch.setenv("ANODEC_KERNEL_PREFETCH", "0")
    slp = _slp_cases(dtype, closed_loop_kwargs)
    monkeypatch.setattr(entries, "_MAKERS", _default_pipeline_makers())
    monkeypatch.setattr(entries, "_ENTRIES", {})
    default = _slp_cases(dtype, closed_loop_kwargs)
    assert len(slp) == len(default)
    differ = [i for i, (a, b) in enumerate(zip(slp, default)) if not np.array_equal(a, b)]
    assert differ == [], f"outputs {differ} differ between the SLP and the default pipeline"


def test_slp_entry_points_give_the_default_pipelines_bits(monkeypatch):
    """The model entry points and the closed loop's (8 and 64 lanes), compiled with LLVM's SLP vectoriser
    (``_compiler._SLPCompiler``), give bit for bit what numba's default pipeline gives (float32, the training
    dtype; the robust recipe's form: anti-windup and feedthrough)."""
    _assert_slp_bits_equal_default(torch.float32, [{}, {"hold": "zoh", "anti_windup": 0.5, "feedthrough": True},
                                                   {"anti_windup": 0.5, "feedthrough": True}], monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_slp_entry_points_give_the_default_pipelines_bits_all_forms(dtype, monkeypatch):
    """The same in both dtypes and every closed-loop form (each hold; anti-windup, its leak-free zone,
    feedthrough, and their combinations)."""
    forms = [{}, {"hold": "zoh"}, {"anti_windup": 0.5}, {"anti_windup": 0.5, "anti_windup_zone": 0.8},
             {"feedthrough": True}, {"anti_windup": 0.5, "feedthrough": True},
             {"anti_windup": 0.5, "anti_windup_zone": 0.8, "feedthrough": True},
             {"hold": "zoh", "anti_windup": 0.5, "feedthrough": True},
             {"hold": "zoh", "anti_windup": 0.5, "anti_windup_zone": 0.8, "feedthrough": True}]
    _assert_slp_bits_equal_default(dtype, forms, monkeypatch)
