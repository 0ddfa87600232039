"""``pip install .`` outside the checkout: the wheel works on its own and never needs (or writes into) the source tree.

The wheel is built from a copy of the package files (so the checkout gets no ``build/`` or ``*.egg-info``),
installed without dependencies into a fresh virtual environment whose only view of the dependencies
(torch, numba, ...) is a ``.pth`` line naming this interpreter's site-packages (a ``--system-site-packages``
venv would see the base interpreter's packages, not this venv's). Commands run from an empty temporary folder
without ``PYTHONPATH``, and the test checks that ``anodec`` comes from the new environment.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from anodec.paper import paths

ROOT = paths.repo_root()


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if "__pycache__" not in p.parts}


class Env:
    def __init__(self, base: Path, wheel: Path, build_log: str) -> None:
        self.base, self.wheel, self.build_log = base, wheel, build_log
        self.venv = base / "venv"
        self.cwd = base / "cwd"
        self.cwd.mkdir()
        self.site = Path(subprocess.check_output([str(self.python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True).strip())

    @property
    def python(self) -> Path:
        return self.venv / "bin" / "python"

    def run(self, *argv: str, timeout: float = 120, **env: str) -> subprocess.CompletedProcess:
        environ = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", paths.ROOT_ENV, "ANODEC_QUICK")}
        environ.update(OMP_NUM_THREADS="1", **env)
        return subprocess.run(list(argv), cwd=self.cwd, env=environ, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Env:
    base = tmp_path_factory.mktemp("install")
    src = base / "src"
    src.mkdir()
    shutil.copytree(ROOT / "anodec", src / "anodec", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    # -v: setuptools' own warnings (deprecated pyproject fields ...) reach the log only in verbose mode
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "-v", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(base / "wheel"), str(src)],
                           check=True, capture_output=True, text=True, timeout=300)
    (wheel,) = (base / "wheel").glob("anodec-*.whl")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(base / "venv")], check=True, timeout=120)
    env = Env(base, wheel, build.stdout + build.stderr)
    # without PYTHONPATH: an anodec.egg-info in a checkout on it would count as "already installed"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(env.python), "install", "-q", "--no-deps", "--no-index", str(wheel)],
                   check=True, capture_output=True, timeout=300, env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    (env.site / "_anodec_test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return env


def test_the_wheel_builds_without_setuptools_warnings_and_ships_types_models_and_licence(installed):
    import zipfile

    warnings = [line.strip() for line in installed.build_log.splitlines() if "SetuptoolsDeprecationWarning" in line or "SetuptoolsWarning" in line]
    assert not warnings, warnings
    with zipfile.ZipFile(installed.wheel) as z:
        names = set(z.namelist())
        (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
        metadata = z.read(meta).decode()
    assert {"anodec/py.typed", "anodec/plants/models/tendon_elbow.xml"} <= names
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert "License-Expression: Apache-2.0" in metadata.splitlines()
    assert (installed.site / "anodec" / "py.typed").is_file()


def test_the_installed_package_is_the_one_imported(installed):
    r = installed.run(str(installed.python), "-c", "import anodec, importlib.metadata as m; print(anodec.__file__); print(m.distribution('anodec')._path)")
    assert r.returncode == 0, r.stderr
    module, dist = r.stdout.split()
    assert Path(module).is_relative_to(installed.site) and Path(dist).is_relative_to(installed.site)
    assert not any(Path(installed.site / "anodec" / d).exists() for d in ("data", "notebooks")), "the wheel carries no repository data"


def test_cli_version_and_the_library_import(installed):
    import anodec

    r = installed.run(str(installed.venv / "bin" / "anodec"), "--version")
    assert r.returncode == 0 and r.stdout.strip() == f"anodec {anodec.__version__}", r.stderr
    r = installed.run(str(installed.python), "-c", "from anodec import design, evaluate, export; from anodec.rig.udp import UdpRig; "
                      "from anodec.rig.emulator import Emulator; import anodec.cli; print('ok')")
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_paper_reproduction_needs_a_root_and_finds_it_from_anodec_root(installed):
    before = _files(installed.site / "anodec")
    r = installed.run(str(installed.venv / "bin" / "anodec"), "reproduce", "--quick")
    assert r.returncode == 2 and "pass --root DIR, or set ANODEC_ROOT" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    r = installed.run(str(installed.python), "-c", "from anodec.paper import datasets, paths; print(paths.data_dir()); print(len(datasets.load_probing(1)))",
                      ANODEC_ROOT=str(ROOT))
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(ROOT / "data"), "6"]
    assert _files(installed.site / "anodec") == before, "nothing written into site-packages"


def test_export_of_a_checkpoint_in_the_installed_package(installed):
    code = ("import anodec; c = anodec.NeuralODEController(); "
            "anodec.checkpoint.save(c, 'ctl', seed=0, dt=0.01, ranges={'u_min': -6.0, 'u_max': 6.0, 'phi_min': -1.0, 'phi_max': 1.0})")
    r = installed.run(str(installed.python), "-c", code)
    assert r.returncode == 0, r.stderr
    r = installed.run(str(installed.venv / "bin" / "anodec"), "export", "ctl.pt", "--out", "export")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (installed.cwd / "export").iterdir()) == ["anodec_controller.c", "anodec_controller.h", "anodec_controller.json"]


@pytest.mark.slow
def test_a_short_design_and_evaluation_in_the_installed_package(installed):
    # slow: numba compiles the kernels afresh for the new install (~25 s on a loaded 2-core machine)
    before = _files(installed.site / "anodec")
    r = installed.run(str(installed.venv / "bin" / "anodec"), "design", "--model-steps", "20", "--controller-steps", "5", "--trial-duration", "1",
                      "--eval-references", "1", "--no-progress", "--out", "d", timeout=600)
    assert r.returncode == 0, r.stderr
    assert "model fit: RMSE" in r.stdout and (installed.cwd / "d" / "controller.pt").is_file()
    r = installed.run(str(installed.venv / "bin" / "anodec"), "evaluate", "d/controller.pt", "--references", "1", timeout=600)
    assert r.returncode == 0 and "ANODEC beats the PI on" in r.stdout, r.stderr
    assert _files(installed.site / "anodec") == before, "nothing but caches written into site-packages"
