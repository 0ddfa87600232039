"""JupyterLab smoke test in a real browser (``make test-lab``; not part of ``make test``).

Starts JupyterLab headless on a free port with a random token, serving a temporary folder that holds a copy
of notebook 01 (so JupyterLab's autosave never writes outputs into the checkout), opens it in headless
Chromium (the system's ``chromium``, driven by Playwright; no browser download), runs every cell in quick
mode (``ANODEC_QUICK=1``, outputs under a temporary ``ANODEC_BUILD_DIR``) and checks that a PNG figure
rendered in the page and that no cell failed. With ``--widget`` (for the explorer, ``10_explorer.ipynb``) it then
picks another reference family in the page's second dropdown and checks that the figure of the first widget
output is drawn again. Exit status 0 on success, 1 on failure.

Usage: ``python tests/lab_smoke.py [--notebook 01_data.ipynb] [--widget] [--timeout 300] [--chromium PATH]``.
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for_server(url: str, proc: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"JupyterLab exited with status {proc.returncode} before it served {url}")
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                if response.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"JupyterLab did not answer {url} within {timeout:g} s")


#: the first figure drawn by a widget (``ipywidgets.interactive_output``), not a cell's own output
WIDGET_FIGURE = ".widget-output img[src^='data:image/png']"


def drive_widget(page, timeout: float) -> str:
    """Select the next option of the page's second dropdown (the explorer's family); return it once the figure redrew."""
    page.wait_for_selector(WIDGET_FIGURE, timeout=timeout * 1000)
    before = page.eval_on_selector(WIDGET_FIGURE, "i => i.src")
    dropdown = page.locator(".widget-dropdown select").nth(1)
    count, selected = dropdown.evaluate("s => [s.options.length, s.selectedIndex]")
    if count < 2:
        raise RuntimeError(f"the second dropdown has {count} option(s); nothing to change")
    target = (selected + 1) % count
    label = dropdown.evaluate("(s, k) => s.options[k].textContent", target).replace("\xa0", " ")
    dropdown.select_option(index=target)
    page.wait_for_function("([sel, before]) => { const i = document.querySelector(sel); "
                           "return i && i.src !== before && i.complete && i.naturalWidth > 0; }",
                           arg=[WIDGET_FIGURE, before], timeout=timeout * 1000)
    return str(label)


def run(notebook: str, timeout: float, chromium: str, widget: bool = False) -> int:
    from playwright.sync_api import sync_playwright

    work = Path(tempfile.mkdtemp(prefix="anodec-lab-"))
    shutil.copy(ROOT / "notebooks" / notebook, work / notebook)
    port, token = free_port(), secrets.token_hex(16)
    env = {**os.environ, "ANODEC_QUICK": "1", "ANODEC_ROOT": str(ROOT), "ANODEC_BUILD_DIR": str(work / "build"),
           "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)}
    ok = False
    log = open(work / "jupyterlab.log", "w")
    server = subprocess.Popen(
        [sys.executable, "-m", "jupyter", "lab", "--no-browser", f"--port={port}", "--ServerApp.ip=127.0.0.1",
         f"--IdentityProvider.token={token}", f"--ServerApp.root_dir={work}", "--LabApp.expose_app_in_browser=True",
         "--ServerApp.port_retries=0", *(["--allow-root"] if hasattr(os, "geteuid") and os.geteuid() == 0 else [])],
        env=env, stdout=log, stderr=subprocess.STDOUT, cwd=work,
    )
    try:
        wait_for_server(f"http://127.0.0.1:{port}/api/status?token={token}", server, 60)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, headless=True, args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"])
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(f"http://127.0.0.1:{port}/lab/tree/{notebook}?token={token}", timeout=60_000)
            page.wait_for_selector(".jp-Notebook .jp-Cell", timeout=60_000)
            page.wait_for_function("() => window.jupyterapp && window.jupyterapp.shell.currentWidget && "
                                   "window.jupyterapp.shell.currentWidget.sessionContext && "
                                   "window.jupyterapp.shell.currentWidget.sessionContext.session && "
                                   "window.jupyterapp.shell.currentWidget.sessionContext.session.kernel", timeout=120_000)
            page.evaluate("() => window.jupyterapp.commands.execute('notebook:run-all-cells')")
            figure = page.wait_for_selector(".jp-OutputArea-output img[src^='data:image/png']", timeout=timeout * 1000)
            assert figure is not None
            page.wait_for_function("() => { const i = document.querySelector(\".jp-OutputArea-output img[src^='data:image/png']\"); "
                                   "return i && i.complete && i.naturalWidth > 0; }", timeout=30_000)
            # every cell done: no "[*]" prompt left
            page.wait_for_function("() => ![...document.querySelectorAll('.jp-InputPrompt')].some(p => p.textContent.includes('*'))",
                                   timeout=timeout * 1000)
            width = page.evaluate("() => document.querySelector(\".jp-OutputArea-output img[src^='data:image/png']\").naturalWidth")
            errors = page.evaluate("() => [...document.querySelectorAll('.jp-OutputArea-output')].filter(e => e.textContent.includes('Traceback')).length")
            picked = drive_widget(page, timeout) if widget and not errors else None
            errors = page.evaluate("() => [...document.querySelectorAll('.jp-OutputArea-output')].filter(e => e.textContent.includes('Traceback')).length")
            page.screenshot(path=str(work / "lab.png"))
            browser.close()
        if errors:
            print(f"test-lab: FAILED: {errors} cell(s) with a traceback in {notebook}; screenshot {work / 'lab.png'}")
            return 1
        if width <= 100:
            print(f"test-lab: FAILED: the figure rendered {width} px wide")
            return 1
        redrawn = f"; picking {picked!r} in a dropdown redrew the widget's figure" if picked is not None else ""
        print(f"test-lab: ok: {notebook} ran in JupyterLab (headless Chromium) in quick mode; a {width} px wide PNG figure rendered{redrawn}")
        ok = True
        return 0
    except Exception as exc:  # report, keep the log
        print(f"test-lab: FAILED: {type(exc).__name__}: {exc}\n  JupyterLab log: {work / 'jupyterlab.log'}")
        return 1
    finally:
        server.terminate()
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()
        if ok:
            shutil.rmtree(work, ignore_errors=True)


def _default_chromium() -> str:
    # Debian's /usr/bin/chromium is a shell wrapper around this binary
    real = Path("/usr/lib/chromium/chromium")
    return str(real) if real.is_file() else shutil.which("chromium") or shutil.which("chromium-browser") or "chromium"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--notebook", default="01_data.ipynb", help="notebook of notebooks/ to run")
    parser.add_argument("--widget", action="store_true", help="then change the second dropdown and wait for the widget's figure to redraw")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds to wait for the figure, for all cells and for a widget's redraw")
    parser.add_argument("--chromium", default=_default_chromium(), help="the browser binary")
    args = parser.parse_args(argv)
    if not shutil.which(args.chromium) and not Path(args.chromium).is_file():
        print(f"test-lab: no Chromium at {args.chromium!r}; install Debian's package: apt-get install -y chromium")
        return 1
    return run(args.notebook, args.timeout, args.chromium, widget=args.widget)


if __name__ == "__main__":
    raise SystemExit(main())
