"""Project files: the licence text, the citation, one version source, the extras."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
import tomllib

import anodec

ROOT = Path(__file__).resolve().parents[1]
#: SHA-256 of the standard Apache License 2.0 text (copied from Debian's /usr/share/common-licenses/Apache-2.0,
#: MD5 3b83ef96387f14655fc854ddc3c6bd57, the file apache.org publishes as LICENSE-2.0.txt)
APACHE_2_SHA256 = "cfc7749b96f63bd31c3c42b5c471bf756814053e847c10f3eb003417bc523d30"


def test_license_is_the_full_apache_2_text():
    text = (ROOT / "LICENSE").read_bytes()
    assert hashlib.sha256(text).hexdigest() == APACHE_2_SHA256
    assert "Apache-2.0" in (ROOT / "pyproject.toml").read_text()


def test_citation_names_the_paper_and_the_package_version():
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["type"] == "software"
    assert cff["version"] == anodec.__version__ and cff["license"] == "Apache-2.0"
    paper = cff["preferred-citation"]
    assert [a["family-names"] for a in paper["authors"]] == ["Bachhuber", "Pawluchin", "Pal", "Boblan", "Seel"]
    assert paper["identifiers"][0]["value"] == "arXiv:2408.03754"


def test_pyproject_has_one_version_source_metadata_and_extras():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    meta = project["project"]
    assert meta["version"] == anodec.__version__  # the one source; anodec._version reads it
    assert "version" not in meta.get("dynamic", [])
    for path in (ROOT / "anodec").rglob("*.py"):  # no second literal anywhere in the package
        assert f'"{meta["version"]}"' not in path.read_text(), path
    assert meta["authors"] and meta["classifiers"] and meta["keywords"]
    extras = meta["optional-dependencies"]
    assert any(d.startswith("ipywidgets") for d in extras["notebooks"])
    assert any(d.startswith("control") for d in extras["control"])
    pins = {line.split("==")[0] for line in (ROOT / "constraints.txt").read_text().splitlines() if "==" in line}
    assert {"ipywidgets", "control"} <= pins
