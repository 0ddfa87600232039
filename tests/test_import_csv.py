"""anodec.data.import_csv: a plain log from a user's own logger, and RMSE in the plant's unit."""

from __future__ import annotations

import numpy as np
import pytest

from anodec.data import Recording, RecordingError, import_csv, load_recording, save_recording, validate_recording
from anodec.metrics import format_rmse, rmse_deg, rmse_in_unit


def write(tmp_path, text: str, name: str = "log.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def log_text(n: int = 20, dt_ms: float = 10.0) -> str:
    rows = ["# my logger v2", "time_ms,pressure,pos_mm,setpoint,temp"]
    for k in range(n):
        rows.append(f"{k * dt_ms:g},{0.1 * k:.3f},{5 + 0.5 * k:.3f},{10.0},{20 + k}")
    return "\n".join(rows) + "\n"


def test_plain_log_with_units_is_carried_through(tmp_path):
    p = write(tmp_path, log_text())
    rec = import_csv(p, t="time_ms", u="pressure", y="pos_mm", reference="setpoint", units={"t": "ms", "u": "bar", "y": "mm"})
    assert isinstance(rec, Recording)
    assert set(rec.columns) == {"t", "u", "phi", "reference"}
    np.testing.assert_allclose(rec.t, np.arange(20) * 0.01, atol=1e-12)
    np.testing.assert_allclose(rec.phi, 5 + 0.5 * np.arange(20), atol=1e-12)
    assert rec.meta["units"] == {"t": "s", "u": "bar", "phi": "mm", "reference": "mm"}
    assert rec.meta["output_unit"] == "mm" and rec.meta["sample_rate_hz"] == pytest.approx(100.0)
    assert rec.meta["source"] == "csv" and rec.meta["source_file"] == "log.csv" and len(rec.meta["source_sha256"]) == 64
    assert rec.meta["ranges_from_data"] == ["u_min", "u_max", "y_min", "y_max"]
    assert (rec.meta["phi_min"], rec.meta["phi_max"]) == (5.0, 14.5)
    validate_recording(rec, "imported")
    # it saves in the package's own format and loads back with its units
    save_recording(tmp_path / "saved", rec)
    back = load_recording(tmp_path / "saved")
    assert back.meta["units"]["phi"] == "mm"
    np.testing.assert_allclose(back.phi, rec.phi)
    # RMSE in the plant's unit, not degrees
    value, unit = rmse_in_unit(rec.phi, rec.reference, rec.meta["units"]["phi"])
    assert unit == "mm" and value == pytest.approx(np.sqrt(np.mean((rec.phi - 10.0) ** 2)))
    assert format_rmse(rec.phi, rec.reference, "mm") == f"RMSE {value:.2f} mm"


def test_radians_are_reported_in_degrees():
    y, r = np.array([0.1, -0.2, 0.05]), np.zeros(3)
    value, unit = rmse_in_unit(y, r, "rad")
    assert unit == "deg" and value == pytest.approx(rmse_deg(y, r))
    assert rmse_in_unit(y, r, "mm")[0] == pytest.approx(np.sqrt(np.mean(y**2)))
    with pytest.raises(ValueError, match="shape"):
        rmse_in_unit(y, r[:2], "mm")


def test_given_ranges_are_checked(tmp_path):
    p = write(tmp_path, log_text())
    kw = dict(t="time_ms", u="pressure", y="pos_mm", units={"t": "ms", "u": "bar", "y": "mm"})
    rec = import_csv(p, u_min=0.0, u_max=6.0, y_min=0.0, y_max=20.0, **kw)
    assert rec.meta["ranges_from_data"] == [] and rec.meta["u_max"] == 6.0
    with pytest.raises(RecordingError, match=r"line 16, column 'pressure': value 1.3.* outside the given range \[0.0, 1.25\]"):
        import_csv(p, u_min=0.0, u_max=1.25, **kw)


def test_jittery_time_needs_a_tolerance_and_keeps_the_stamps(tmp_path):
    text = "t,u,y\n0,0,0\n0.0101,1,1\n0.0199,1,1\n0.03,0,0\n"
    p = write(tmp_path, text)
    with pytest.raises(RecordingError, match=r"line 3, column 't'.*non-uniform"):
        import_csv(p, units={"u": "V", "y": "rad"})
    rec = import_csv(p, units={"u": "V", "y": "rad"}, time_tolerance=2e-4)
    np.testing.assert_allclose(rec.t, [0, 0.01, 0.02, 0.03], atol=1e-15)
    np.testing.assert_allclose(rec["t_logged"], [0, 0.0101, 0.0199, 0.03])
    validate_recording(rec, "jitter")


@pytest.mark.parametrize(
    "text, kwargs, message",
    [
        ("t,u,y\n0,1,2\n0.01,1,2\n", {"y": "pos"}, r"line 1: missing column\(s\) 'pos' \(y\); the header has \['t', 'u', 'y'\]"),
        ("t,u,y\n0,1,2\n0.01,abc,2\n", {}, r"line 3, column 'u': 'abc' is not a number"),
        ("t,u,y\n0,1,2\n\n# pause\n0.01,1,nan\n", {}, r"line 5, column 'y': 'nan' is not finite"),
        ("t,u,y\n0,1,2\n0.01,1,inf\n", {}, r"line 3, column 'y': 'inf' is not finite"),
        ("t,u,y\n0,1,2\n0.01,1\n", {}, r"line 3, column 'y': row has 2 field\(s\), the header 3"),
        ("t,u,y\n0,1,2\n0.01,1,2\n0.02,1,2\n0.05,1,2\n0.06,1,2\n", {}, r"line \d, column 't'.*non-uniform"),
        ("t,u,y\n0,1,2\n0.01,1,2\n0.01,1,2\n", {}, r"line 4, column 't': time 0.01 does not increase \(previous line 3"),
        ("t,u,y\n0,1,2\n", {}, r"1 sample\(s\) after the header at line 1; need at least 2"),
        ("", {}, r"empty file"),
        ("t,u,y\n0,1,2\n0.01,1,2\n", {"units": {"u": "bar"}}, r"units must name the unit of \['y'\]"),
        ("t,u,y\n0,1,2\n0.01,1,2\n", {"units": {"u": "bar", "y": "mm", "t": "min"}}, r"time unit 'min' not supported"),
        ("t,u,y\n0,1,2\n0.01,1,2\n", {"units": {"u": "bar", "y": "mm", "phi": "rad"}}, r"unknown key\(s\) \['phi'\]"),
    ],
)
def test_bad_input_names_line_and_column(tmp_path, text, kwargs, message):
    p = write(tmp_path, text)
    kwargs = {"units": {"u": "bar", "y": "mm"}, **kwargs}
    with pytest.raises(RecordingError, match=message) as info:
        import_csv(p, **kwargs)
    assert str(p) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(RecordingError, match="not found"):
        import_csv(tmp_path / "nope.csv", units={"u": "bar", "y": "mm"})


def test_semicolon_delimiter_and_bom(tmp_path):
    p = tmp_path / "excel.csv"
    p.write_bytes("\ufefft;u;y\n0;1;2\n0.5;1;3\n1.0;1;4\n".encode("utf-8"))
    rec = import_csv(p, units={"u": "%", "y": "deg"}, delimiter=";")
    assert rec.meta["sample_rate_hz"] == pytest.approx(2.0)
    assert rmse_in_unit(rec.phi, np.full(3, 3.0), "deg") == (pytest.approx(np.sqrt(2 / 3)), "deg")


def test_a_missing_sample_is_named_at_its_line_not_where_the_mean_grid_drifts(tmp_path):
    """Issue 30: the sample of line 202 is missing; the error named line 3 (the mean step is off from the start)."""
    rows = [f"{k * 0.01:.2f},1,2" for k in range(300) if k != 200]  # sample 200 missing
    p = write(tmp_path, "t,u,y\n" + "\n".join(rows) + "\n")
    with pytest.raises(RecordingError, match=r"line 202, column 't': time 2.01 s comes 0.02 s after the previous "
                                             r"sample \(line 201\), the typical step is 0.01 s: a missing or extra"):
        import_csv(p, units={"u": "bar", "y": "mm"})
