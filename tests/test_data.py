"""Recording format: round trip, atomic writes, every loader check, the streaming writer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from anodec.data import (
    REQUIRED_META,
    Recording,
    RecordingError,
    RecordingWriter,
    load_recording,
    recording_paths,
    save_recording,
)


def _rec(n: int = 50, **extra) -> Recording:
    t = np.arange(n) * 0.01
    return Recording.new(
        {"t": t, "u": 3 * np.sin(t), "phi": 0.5 * np.cos(t), "p1": np.full(n, 3.0)},
        setup=1, source="twin", seed=0, param_hash="abc", start_time="2025-01-01T00:00:00Z", **extra,
    )


def _saved(tmp_path, rec=None):
    stem = tmp_path / "trial"
    save_recording(stem, rec or _rec())
    return stem, *recording_paths(stem)


def _rewrite(csv, js, text: str) -> None:
    """Replace the CSV and fix the sidecar checksum and row count (so only the targeted check fires)."""
    import hashlib

    csv.write_text(text)
    meta = json.loads(js.read_text())
    meta["csv_sha256"] = hashlib.sha256(text.encode()).hexdigest()
    meta["n_rows"] = len(text.strip().split("\n")) - 1
    js.write_text(json.dumps(meta))


def test_round_trip(tmp_path):
    rec = _rec()
    stem, csv, js = _saved(tmp_path, rec)
    back = load_recording(stem)
    assert list(back.columns) == ["t", "u", "phi", "p1"]
    np.testing.assert_allclose(back.u, rec.u, rtol=1e-6)
    np.testing.assert_allclose(back.phi, rec.phi, rtol=1e-6)
    for key in REQUIRED_META:
        assert key in back.meta
    assert back.meta["units"]["p1"] == "bar"
    assert load_recording(csv).n_samples == 50 and load_recording(js).n_samples == 50
    assert not list(tmp_path.glob("*.tmp")), "temporary files left behind"


def test_missing_sidecar(tmp_path):
    stem, csv, js = _saved(tmp_path)
    js.unlink()
    with pytest.raises(RecordingError, match="sidecar not found"):
        load_recording(stem)


def test_checksum_mismatch(tmp_path):
    stem, csv, js = _saved(tmp_path)
    csv.write_text(csv.read_text().replace("\n0.01,", "\n0.01,1", 1))
    with pytest.raises(RecordingError, match="checksum mismatch"):
        load_recording(stem)


def test_missing_column(tmp_path):
    stem, csv, js = _saved(tmp_path)
    lines = csv.read_text().strip().split("\n")
    _rewrite(csv, js, "\n".join(",".join(line.split(",")[:3]) for line in lines) + "\n")
    with pytest.raises(RecordingError, match=r"missing \['p1'\]"):
        load_recording(stem)


def test_extra_column(tmp_path):
    stem, csv, js = _saved(tmp_path)
    lines = csv.read_text().strip().split("\n")
    text = "\n".join([lines[0] + ",x"] + [line + ",1" for line in lines[1:]]) + "\n"
    _rewrite(csv, js, text)
    with pytest.raises(RecordingError, match=r"extra \['x'\]"):
        load_recording(stem)


def test_required_column_missing_on_save(tmp_path):
    rec = _rec()
    del rec.columns["phi"]
    with pytest.raises(RecordingError, match="missing column"):
        save_recording(tmp_path / "x", rec)


def test_non_uniform_sampling(tmp_path):
    stem, csv, js = _saved(tmp_path)
    lines = csv.read_text().split("\n")
    lines[11] = "0.1005," + lines[11].split(",", 1)[1]  # data row 10 at 0.1005 s instead of 0.10 s
    _rewrite(csv, js, "\n".join(lines))
    with pytest.raises(RecordingError, match=r"line 12 \(data row 11\), field 't'"):
        load_recording(stem)


def test_wrong_sample_rate(tmp_path):
    stem, csv, js = _saved(tmp_path)
    meta = json.loads(js.read_text())
    meta["sample_rate_hz"] = 200.0
    js.write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match="sample_rate_hz=200"):
        load_recording(stem)


def _set_cell(csv, js, line: int, field: int, text: str) -> None:
    """Put ``text`` at ``field`` of ``line`` (0: the header) and fix the sidecar (see :func:`_rewrite`)."""
    lines = csv.read_text().split("\n")
    cells = lines[line].split(",")
    cells[field] = text
    lines[line] = ",".join(cells)
    _rewrite(csv, js, "\n".join(lines))


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_nan_inf(tmp_path, bad):
    stem, csv, js = _saved(tmp_path)
    _set_cell(csv, js, 5, 2, bad)
    with pytest.raises(RecordingError, match=r"line 6 \(data row 5\), field 'phi'.*not finite"):
        load_recording(stem)


def test_unparsable_value(tmp_path):
    stem, csv, js = _saved(tmp_path)
    lines = csv.read_text().split("\n")
    lines[3] = lines[3].replace(",", ",abc", 1)
    _rewrite(csv, js, "\n".join(lines))
    with pytest.raises(RecordingError, match=r"line 4 .*field 'u'.*not a number"):
        load_recording(stem)


def test_row_length_mismatch(tmp_path):
    stem, csv, js = _saved(tmp_path)
    lines = csv.read_text().split("\n")
    lines[7] = lines[7].rsplit(",", 1)[0]
    _rewrite(csv, js, "\n".join(lines))
    with pytest.raises(RecordingError, match=r"line 8 \(data row 7\): 3 fields, expected 4"):
        load_recording(stem)


def test_row_count_mismatch(tmp_path):
    stem, csv, js = _saved(tmp_path)
    meta = json.loads(js.read_text())
    meta["n_rows"] = 51
    js.write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match="length mismatch"):
        load_recording(stem)


def test_column_length_mismatch_on_save(tmp_path):
    rec = _rec()
    rec.columns["p1"] = rec.columns["p1"][:-1]
    with pytest.raises(RecordingError, match="length mismatch: column 'p1' has 49 rows"):
        save_recording(tmp_path / "x", rec)


def test_u_out_of_range(tmp_path):
    stem, csv, js = _saved(tmp_path)
    meta = json.loads(js.read_text())
    meta["u_max"] = 1.0
    js.write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match=r"field 'u': value .* outside the declared range \[-6.0, 1.0\]"):
        load_recording(stem)


def test_phi_out_of_range(tmp_path):
    rec = _rec()
    rec.columns["phi"][20] = 1.2
    with pytest.raises(RecordingError, match=r"row 20, field 'phi': value 1.2 outside"):
        save_recording(tmp_path / "x", rec)
    rec.meta["phi_margin"] = 0.25  # an explicit wider margin is honoured
    save_recording(tmp_path / "x", rec)
    assert load_recording(tmp_path / "x").phi[20] == pytest.approx(1.2)


def test_missing_meta(tmp_path):
    stem, csv, js = _saved(tmp_path)
    meta = json.loads(js.read_text())
    del meta["start_time"]
    js.write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match="missing.*start_time"):
        load_recording(stem)


def test_error_is_value_error_and_names_file(tmp_path):
    stem, csv, js = _saved(tmp_path)
    js.unlink()
    with pytest.raises(ValueError, match=str(js.name)):
        load_recording(stem)


def test_atomic_overwrite_keeps_old_on_failure(tmp_path, monkeypatch):
    stem, csv, js = _saved(tmp_path)
    before = csv.read_bytes()
    import anodec.data as d

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(d.os, "replace", boom)
    with pytest.raises(OSError):
        save_recording(stem, _rec(60))
    monkeypatch.undo()
    assert csv.read_bytes() == before and load_recording(stem).n_samples == 50
    assert not list(tmp_path.glob("*.tmp"))


def test_reference_kind(tmp_path):
    t = np.arange(20) * 0.01
    rec = Recording.new({"t": t, "reference": np.full(20, 0.3)}, setup=2, source="reference", kind="reference")
    save_recording(tmp_path / "r", rec)
    assert load_recording(tmp_path / "r").reference[0] == pytest.approx(0.3)


def test_writer_complete(tmp_path):
    meta = {"setup": 1, "source": "rig", "units": {}}
    with RecordingWriter(tmp_path / "w", ["t", "u", "phi"], meta, expected_rows=10, flush_every=3) as w:
        for k in range(10):
            w.append(k * 0.01, 1.0, 0.1)
    rec = load_recording(tmp_path / "w")
    assert rec.n_samples == 10 and rec.meta["interrupted"] is False
    assert not (tmp_path / "w.partial.csv").exists()


def test_writer_exception_saves_interrupted(tmp_path):
    meta = {"setup": 1, "source": "rig"}
    with pytest.raises(KeyboardInterrupt):
        with RecordingWriter(tmp_path / "w", ["t", "u", "phi"], meta, expected_rows=100) as w:
            for k in range(7):
                w.append(t=k * 0.01, u=0.5, phi=0.2)
            raise KeyboardInterrupt("operator stop")
    rec = load_recording(tmp_path / "w")
    assert rec.n_samples == 7
    assert rec.meta["interrupted"] is True and "KeyboardInterrupt" in rec.meta["interrupt_reason"]


def test_writer_short_close_and_bad_rows(tmp_path):
    w = RecordingWriter(tmp_path / "w", ["t", "u", "phi"], {"setup": 1, "source": "rig"}, expected_rows=5)
    w.append(0.0, 0.0, 0.0)
    with pytest.raises(RecordingError, match="field 'phi': nan is not finite"):
        w.append(0.01, 0.0, float("nan"))
    with pytest.raises(RecordingError, match="field 'u': 7.0 outside"):
        w.append(0.01, 7.0, 0.0)
    w.append(0.01, 0.0, 0.0)
    w.close()
    rec = load_recording(tmp_path / "w")
    assert rec.n_samples == 2 and rec.meta["interrupt_reason"] == "closed after 2 of 5 expected rows"


def test_writer_recover_after_crash(tmp_path):
    w = RecordingWriter(tmp_path / "w", ["t", "u", "phi"], {"setup": 1, "source": "rig"}, flush_every=1)
    for k in range(4):
        w.append(k * 0.01, 0.0, 0.0)
    w._fh.write("0.04,0.0")  # a torn last line, then the process dies
    w._fh.flush()
    w._fh.close()
    RecordingWriter.recover(tmp_path / "w")
    rec = load_recording(tmp_path / "w")
    assert rec.n_samples == 4 and rec.meta["interrupted"] is True


# -- nothing overwritten, full precision, format version (issue 12) ---------------------------------------------
def test_save_refuses_to_overwrite_and_keeps_dotted_stems(tmp_path):
    from anodec.data import RecordingExistsError

    first = save_recording(tmp_path / "run.v2", _rec(50))
    assert first.name == "run.v2.csv" and (tmp_path / "run.v2.json").exists()
    before = first.read_bytes()
    with pytest.raises(RecordingExistsError, match="refusing to overwrite"):
        save_recording(tmp_path / "run.v2", _rec(20))
    assert first.read_bytes() == before
    save_recording(tmp_path / "run.v2", _rec(20), overwrite=True)
    assert load_recording(tmp_path / "run.v2").n_samples == 20
    assert load_recording(tmp_path / "run.v2.csv").n_samples == 20


def test_writer_refuses_an_existing_stem_and_never_truncates_a_crash_leftover(tmp_path):
    from anodec.data import RecordingExistsError

    meta = {"setup": 1, "source": "rig"}
    save_recording(tmp_path / "done", _rec(10))
    with pytest.raises(RecordingExistsError, match="never replaces"):
        RecordingWriter(tmp_path / "done", ["t", "u", "phi"], meta)
    w = RecordingWriter(tmp_path / "crash", ["t", "u", "phi"], meta, flush_every=1)
    for k in range(30):
        w.append(k * 0.01, 1.0, 0.5)
    w._fh.close()  # the process dies here: the partial file is all that is left
    leftover = (tmp_path / "crash.partial.csv").read_bytes()
    with pytest.raises(RecordingExistsError, match="recover it first"):
        RecordingWriter(tmp_path / "crash", ["t", "u", "phi"], meta)
    assert (tmp_path / "crash.partial.csv").read_bytes() == leftover  # not truncated
    rec = load_recording(RecordingWriter.recover(tmp_path / "crash"))
    assert rec.n_samples == 30 and rec.meta["interrupted"]


def test_writer_rejects_non_numeric_values(tmp_path):
    w = RecordingWriter(tmp_path / "w", ["t", "u", "phi"], {"setup": 1, "source": "rig"})
    for bad in ("0.5", True):
        with pytest.raises(RecordingError, match="not a number"):
            w.append(0.0, 0.0, bad)
    w.close()


def test_large_time_offsets_keep_full_precision(tmp_path):
    n = 20
    rec = Recording.new({"t": 1e9 + np.arange(n) * 0.01, "u": np.zeros(n), "phi": np.zeros(n)}, setup=1, source="rig")
    path = save_recording(tmp_path / "late", rec)
    back = load_recording(path)
    assert np.unique(back.t).size == n
    np.testing.assert_allclose(np.diff(back.t), 0.01, atol=1e-6)
    # a file whose times collapsed (as version-1 writers produced at t0 = 1e9 s) is refused
    csv, js = recording_paths(tmp_path / "late")
    lines = csv.read_text().splitlines()
    collapsed = [lines[0]] + ["1e+09," + ",".join(x.split(",")[1:]) for x in lines[1:]]
    _rewrite(csv, js, "\n".join(collapsed) + "\n")
    with pytest.raises(RecordingError, match="field 't'"):
        load_recording(csv)


@pytest.mark.parametrize("version", [99, 0, "1", None, True])
def test_unknown_format_version_is_refused(tmp_path, version):
    stem, csv, js = _saved(tmp_path)
    meta = json.loads(js.read_text())
    if version is None:
        del meta["format_version"]
    else:
        meta["format_version"] = version
    js.write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match="format_version"):
        load_recording(stem)


def test_committed_data_files_still_load():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "data"
    csvs = sorted(p for p in root.rglob("*.csv"))
    assert len(csvs) > 10
    for p in csvs:
        assert load_recording(p).n_samples > 0


def test_recorder_sessions_go_to_new_folders(tmp_path):
    from anodec.rig import TrialRecorder
    from anodec.rig.realtime import RECORD_COLUMNS

    row = {c: 0.0 for c in RECORD_COLUMNS}
    paths = []
    for n in (201, 21):  # the issue: a second session on the same folder turned 201 rows into 21
        r = TrialRecorder(tmp_path / "rec")
        r.begin({"kind": "trial", "setup": 1, "source": "rig"})
        for k in range(n):
            r.append({**row, "t": k * 0.01, "k": k})
        paths.append(r.finish())
    assert paths[0].parent != paths[1].parent and paths[0].name == paths[1].name == "trial_000.csv"
    assert [load_recording(p).n_samples for p in paths] == [201, 21]
    np.testing.assert_array_equal(load_recording(paths[0])["k"], np.arange(201))


# -- issue 30: hardened loader, strict numbers, a fast parser that reads the same bits ---------------------------
@pytest.mark.parametrize("field, value, message", [
    ("columns", None, "sidecar field 'columns' must be a list"),
    ("columns", "t,u,phi", "sidecar field 'columns' must be a list"),
    ("columns", ["t", "t"], "sidecar field 'columns' must be a list of 1 to 1024 distinct"),
    ("columns", [1, 2], "sidecar field 'columns' must be a list"),
    ("n_rows", None, "sidecar field 'n_rows' must be a whole number"),
    ("n_rows", "50", "sidecar field 'n_rows' must be a whole number"),
    ("n_rows", True, "sidecar field 'n_rows' must be a whole number"),
    ("n_rows", -1, "sidecar field 'n_rows' must be a whole number"),
    ("csv_sha256", 5, "sidecar field 'csv_sha256' must be a SHA-256"),
    ("format_version", [1], "sidecar field 'format_version' is \\[1\\]"),
    ("format_version", 1.0, "sidecar field 'format_version' is 1.0"),
    ("kind", ["trial"], "meta field 'kind' must be one of"),
    ("kind", {"a": 1}, "meta field 'kind' must be one of"),
    ("units", None, "meta field 'units' must map column"),
    ("units", {"t": 1, "u": "bar", "phi": "rad", "p1": "bar"}, "meta field 'units' must map column"),
    ("sample_rate_hz", "100", "meta field 'sample_rate_hz' must be a finite number"),
    ("interrupted", "no", "meta field 'interrupted' must be true/false"),
    ("phi_margin", "wide", "meta field 'phi_margin' must be a finite number >= 0"),
    ("phi_margin", -1, "meta field 'phi_margin' must be a finite number >= 0"),
    ("seed", "0", "meta field 'seed' must be an integer or null"),
    ("seed", 0.5, "meta field 'seed' must be an integer or null"),
    ("source", None, "meta field 'source' must be a string"),
    ("start_time", 2025, "meta field 'start_time' must be a string"),
    ("setup", "one", "meta field 'setup' must be an integer or null"),
    ("interrupt_reason", 3, "meta field 'interrupt_reason' must be a string or null"),
    ("param_hash", ["abc"], "meta field 'param_hash' must be a string or null"),
])
def test_wrong_types_anywhere_in_the_sidecar_are_recording_errors(tmp_path, field, value, message):
    stem, csv, js = _saved(tmp_path)
    meta = json.loads(js.read_text())
    meta[field] = value
    js.write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match=message) as info:
        load_recording(stem)
    assert str(js) in str(info.value)


def test_deep_and_oversized_sidecars_are_recording_errors(tmp_path):
    from anodec._io import MAX_SIDECAR_BYTES

    stem, csv, js = _saved(tmp_path)
    js.write_text('{"a": ' + "[" * 100_000 + "]" * 100_000 + "}")  # RecursionError in json.loads
    with pytest.raises(RecordingError, match="nested too deeply"):
        load_recording(stem)
    js.write_bytes(b" " * (MAX_SIDECAR_BYTES + 1))
    with pytest.raises(RecordingError, match="a sidecar is at most"):
        load_recording(stem)


@pytest.mark.parametrize("cell", ["1_0", " 1", "1 ", "0x1", "1e", "--1", "", "1,5"])
def test_numbers_float_would_take_are_refused_with_line_and_field(tmp_path, cell):
    stem, csv, js = _saved(tmp_path)
    _set_cell(csv, js, 2, 1, cell)
    with pytest.raises(RecordingError, match=r"line 3 \(data row 2\)"):
        load_recording(stem)
    if cell != "1,5":
        with pytest.raises(RecordingError, match=rf"line 3 \(data row 2\), field 'u': {cell!r} is not a number"):
            load_recording(stem)


def test_the_fast_parser_reads_the_same_bits_as_the_strict_one(tmp_path, monkeypatch):
    from anodec import data

    rng = np.random.default_rng(7)
    n = 3000
    t = np.arange(n) * 0.01
    cols = {"t": t, "u": rng.uniform(-6, 6, n), "phi": rng.uniform(-1, 1, n) * 10.0 ** rng.integers(-12, 0, n)}
    stem, csv, js = _saved(tmp_path, Recording.new(cols, source="twin", start_time="2025-01-01T00:00:00Z"))
    text = csv.read_text().split("\n")  # every value at full precision, exponents both ways
    body = [text[0]] + [",".join(repr(float(cols[c][i])) for c in ("t", "u", "phi")) for i in range(n)]
    _rewrite(csv, js, "\n".join(body) + "\n")
    calls = []
    real = np.loadtxt
    monkeypatch.setattr(data.np, "loadtxt", lambda *a, **k: calls.append(1) or real(*a, **k))
    monkeypatch.setattr(data, "_BLOCK_BYTES", 10_000)  # many blocks
    fast = load_recording(stem)
    blocks = len(calls)
    assert blocks > 5
    monkeypatch.setattr(data, "_ROW_BYTE", __import__("re").compile(rb"."))  # every file takes the strict path
    strict = load_recording(stem)
    assert len(calls) == blocks
    for c in ("t", "u", "phi"):
        assert fast[c].tobytes() == strict[c].tobytes() == np.asarray(cols[c]).tobytes()
        assert fast[c].flags.c_contiguous


def test_loading_does_not_hold_a_python_float_per_value(tmp_path):
    """A 100k-row recording loads within a few times its own size (the strict reader needed ~8x)."""
    import subprocess
    import sys

    n = 100_000
    t = np.arange(n) * 0.01
    stem, csv, js = _saved(tmp_path, Recording.new({"t": t, "u": np.sin(t), "phi": 0.5 * np.cos(t)}, source="twin",
                                                   start_time="2025-01-01T00:00:00Z"))
    probe = ("import resource, sys; from anodec.data import load_recording; "
             "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; load_recording(sys.argv[1]); "
             "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)")
    out = subprocess.run([sys.executable, "-c", probe, str(stem)], capture_output=True, text=True, check=True)
    grown_kib = int(out.stdout.strip())
    assert grown_kib * 1024 < 4 * csv.stat().st_size, (grown_kib, csv.stat().st_size)
