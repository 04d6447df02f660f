"""Rig-log reader and writer (`data.logs`): round trips, units, and one test per refusal.

Refusal tests check the whole location of the one-line message: the file, then the line (and
the column where one applies), then the reason.
"""

import os
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from data import sensors
from data.logs import (
    CANONICAL_COLUMNS,
    LogError,
    RigLog,
    check_log,
    make_log,
    read_log,
    write_log,
)

HEADER = ["t_s", "z_m", "p1_MPa", "p2_MPa", "u1_V", "u2_V"]


def rows(n: int = 4) -> list[list[str]]:
    """A valid log's cells: 1 ms period, the paper's start state, valves at null."""
    return [[f"{k * 0.001:.3f}", "0.03", "0.23", "0.24366", "5", "5"] for k in range(n)]


def csv_file(
    tmp_path: Path,
    body: list[list[str]] | None = None,
    header: list[str] | None = None,
    meta: list[str] | None = None,
    name: str = "log.csv",
) -> Path:
    """Write a log file: metadata lines, header (line len(meta) + 1), rows after it."""
    lines = list(meta or [])
    lines.append(",".join(HEADER if header is None else header))
    lines += [",".join(r) for r in (rows() if body is None else body)]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def where(path: Path, line: int, column: int | None = None, name: str | None = None) -> str:
    """The start of a LogError message, as a regex."""
    loc = f"{re.escape(str(path))}: line {line}"
    if column is not None:
        loc += f", column {column} '{re.escape(name or '')}'"
    return loc + ": "


def paper_log(n: int = 50, **kw) -> RigLog:
    t = np.arange(n) * 1e-3
    return make_log(
        t,
        0.03 + 0.06 * t,
        np.linspace(0.23e6, 0.3e6, n),
        np.linspace(0.24366e6, 0.31366e6, n),
        np.linspace(5.0, 6.5, n),
        np.linspace(5.0, 3.5, n),
        **kw,
    )


def assert_same(a: RigLog, b: RigLog) -> None:
    for name in ("t", "z", "p1", "p2", "u1", "u2", "v", "contact"):
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
        else:
            np.testing.assert_array_equal(x, y, err_msg=name, strict=True)
    assert a.extra.keys() == b.extra.keys()
    for key in a.extra:
        np.testing.assert_array_equal(a.extra[key], b.extra[key], err_msg=key, strict=True)
    assert a.meta == b.meta


# --------------------------------------------------------------------------------------------
# Reading valid logs


def test_reads_valid_log_in_si(tmp_path):
    path = csv_file(tmp_path, meta=["# supply_MPa: 0.52", "# Tc_s: 0.001", "# source: rig-1"])
    log = read_log(path)
    assert len(log) == 4
    assert log.source == str(path)
    assert log.meta == {"supply_MPa": "0.52", "Tc_s": "0.001", "source": "rig-1"}
    np.testing.assert_array_equal(log.t, [0.0, 0.001, 0.002, 0.003])
    np.testing.assert_array_equal(log.p1, np.full(4, 230000.0))
    np.testing.assert_array_equal(log.p2, np.full(4, 243660.0))
    assert log.Tc == pytest.approx(1e-3, rel=1e-12)
    assert log.v is None and log.contact is None and log.extra == {}
    for a in (log.t, log.z, log.p1, log.p2, log.u1, log.u2):
        assert a.dtype == np.float64 and a.ndim == 1 and not a.flags.writeable


@pytest.mark.parametrize(
    ("quantity", "unit", "cell", "si"),
    [
        ("t", "s", "0.002", 0.002),
        ("t", "ms", "2", 0.002),
        ("z", "m", "0.125", 0.125),
        ("z", "mm", "125", 0.125),
        ("p1", "MPa", "0.23", 230000.0),
        ("p1", "kPa", "230", 230000.0),
        ("p1", "Pa", "230000", 230000.0),
        ("p1", "bar", "2.3", 230000.0),
        ("p2", "MPa", "0.24366", 243660.0),
        ("p2", "kPa", "243.66", 243660.0),
        ("p2", "Pa", "243660", 243660.0),
        ("p2", "bar", "2.4366", 243660.0),
        ("u1", "V", "7.5", 7.5),
        ("u2", "V", "2.5", 2.5),
        ("v", "mps", "-0.05", -0.05),
        ("v", "mmps", "-50", -0.05),
        ("contact", None, "1", 1.0),
    ],
)
def test_every_unit_converts_to_si(tmp_path, quantity, unit, cell, si):
    name = quantity if unit is None else f"{quantity}_{unit}"
    header = [name if h.rpartition("_")[0] == quantity else h for h in HEADER]
    body = rows()
    if name not in header:  # an optional quantity: add its column
        header.append(name)
        body = [r + [cell] for r in body]
    j = header.index(name)
    if quantity == "t":  # keep time increasing: the cell is row 2's time, rows 0..3 scaled alike
        scale = {"s": 1e-3, "ms": 1.0}[unit]
        for k, r in enumerate(body):
            r[j] = repr(k * scale) if unit == "s" else str(k)
    else:
        for r in body:
            r[j] = cell
    log = read_log(csv_file(tmp_path, body, header))
    got = getattr(log, quantity)
    row = 2 if quantity == "t" else 0
    assert got[row] == si  # exact: the decimal text is scaled, then rounded once


def test_columns_in_any_order_with_extras_crlf_bom_and_trailing_blank_lines(tmp_path):
    text = (
        "\ufeff# note: bench test, valve 2 replaced\r\n"
        "\r\n"
        "mode,u2_V,p2_kPa,F_N,t_ms,z_mm,u1_V,p1_bar,contact\r\n"
        "idle,5,243.66,1.5,0,30,5,2.3,0\r\n"
        "push,5,243.66,nan,1,30,5,2.3,1\r\n"
        "\r\n\r\n"
    )
    path = tmp_path / "odd.csv"
    path.write_bytes(text.encode("utf-8"))
    log = read_log(path)
    assert log.meta == {"note": "bench test, valve 2 replaced"}
    np.testing.assert_array_equal(log.t, [0.0, 0.001])
    np.testing.assert_array_equal(log.z, [0.03, 0.03])
    np.testing.assert_array_equal(log.p1, [230000.0, 230000.0])
    np.testing.assert_array_equal(log.contact, [0.0, 1.0])
    assert list(log.extra) == ["mode", "F_N"]
    np.testing.assert_array_equal(log.extra["mode"], np.array(["idle", "push"]))
    assert log.extra["F_N"].dtype == np.float64
    assert log.extra["F_N"][0] == 1.5 and np.isnan(log.extra["F_N"][1])


def test_values_at_the_sensor_limits_are_accepted(tmp_path):
    body = rows()
    body[1][1] = "0"  # bottom stop
    body[2][1] = "0.25"  # top stop
    body[1][2] = "0"  # chamber at atmosphere
    body[2][2] = "1.0"  # the PSE520's rated maximum
    body[1][4] = "0"
    body[2][4] = "10"
    log = read_log(csv_file(tmp_path, body))
    assert log.z[2] == 0.25 and log.p1[2] == 1.0e6 and log.u1[2] == 10.0


# --------------------------------------------------------------------------------------------
# Writing and round trips


def test_write_canonical_form(tmp_path):
    log = paper_log(3, v=[0.0, 0.06, 0.06], meta={"Tc_s": "0.001", "supply_MPa": "0.52"})
    path = tmp_path / "trajectory.csv"
    write_log(path, log)
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[:2] == ["# Tc_s: 0.001", "# supply_MPa: 0.52"]
    assert lines[2] == ",".join(CANONICAL_COLUMNS)
    assert lines[3] == "0.0,0.03,0.0,0.23,0.24366,5.0,5.0"
    assert len(lines) == 6


def test_write_without_velocity_omits_the_column(tmp_path):
    path = tmp_path / "no_v.csv"
    write_log(path, paper_log(3))
    header = path.read_text(encoding="utf-8").splitlines()[0]
    assert header == "t_s,z_m,p1_MPa,p2_MPa,u1_V,u2_V"
    assert read_log(path).v is None


def test_round_trip_with_everything(tmp_path):
    n = 20
    log = paper_log(
        n,
        v=np.linspace(-0.3, 0.3, n),
        contact=(np.arange(n) % 2).astype(float),
        extra={"F_N": np.linspace(0, 1, n) / 3, "mode": np.array(["a,b", 'say "hi"'] * 10)},
        meta={"Tc_s": "0.001", "source": "rig-2026-03-02", "note": "a: b"},
    )
    path = tmp_path / "all.csv"
    write_log(path, log)
    back = read_log(path)
    assert_same(log, back)
    assert back.source == str(path)


@st.composite
def rig_logs(draw) -> RigLog:
    n = draw(st.integers(2, 40))
    t0 = draw(st.floats(0.0, 1e3, allow_nan=False, allow_infinity=False))
    tc = draw(st.floats(1e-4, 0.1, allow_nan=False, allow_infinity=False))

    def col(lo: float, hi: float) -> np.ndarray:
        return np.array(
            draw(
                st.lists(
                    st.floats(lo, hi, allow_nan=False, allow_infinity=False), min_size=n, max_size=n
                )
            )
        )

    has_v = draw(st.booleans())
    has_contact = draw(st.booleans())
    return make_log(
        t0 + tc * np.arange(n),
        col(0.0, sensors.STROKE_M),
        col(sensors.PRESSURE_LOG_MIN_PA, sensors.PRESSURE_LOG_MAX_PA),
        col(sensors.PRESSURE_LOG_MIN_PA, sensors.PRESSURE_LOG_MAX_PA),
        col(0.0, 10.0),
        col(0.0, 10.0),
        v=col(-1e300, 1e300) if has_v else None,
        contact=col(0.0, 1.0).round() if has_contact else None,
        extra={"x_m": col(-1e-300, 1e300)} if draw(st.booleans()) else None,
    )


@settings(max_examples=100, deadline=None)
@given(log=rig_logs())
def test_round_trip_is_exact(tmp_path_factory, log):
    path = tmp_path_factory.mktemp("rt") / "log.csv"
    write_log(path, log)
    assert_same(log, read_log(path))


# --------------------------------------------------------------------------------------------
# Writing refuses what reading would refuse, and never leaves a half-written file


def test_write_refuses_a_log_the_reader_would_refuse_and_keeps_the_old_file(tmp_path):
    path = tmp_path / "out.csv"
    path.write_text("old contents\n", encoding="utf-8")
    log = paper_log(5, meta={"Tc_s": "0.001"})
    bad = make_log(log.t, log.z, log.p1 * 10, log.p2, log.u1, log.u2, meta=log.meta)
    match = re.escape(str(path)) + r": row 0, 'p1' \(line 3 as written\): .*nothing written"
    with pytest.raises(LogError, match=match):
        write_log(path, bad)
    assert path.read_text(encoding="utf-8") == "old contents\n"
    assert os.listdir(tmp_path) == ["out.csv"]


def test_write_failure_midway_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "out.csv"
    path.write_text("old contents\n", encoding="utf-8")

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        write_log(path, paper_log())
    assert path.read_text(encoding="utf-8") == "old contents\n"
    assert os.listdir(tmp_path) == ["out.csv"]


def test_write_keeps_the_mode_a_plain_open_would_give(tmp_path):
    path = tmp_path / "new.csv"
    write_log(path, paper_log())
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask


def test_check_log_names_source_row_and_quantity():
    log = paper_log(5, source="sim")
    bad = make_log(log.t, log.z, log.p1, log.p2, log.u1, log.u2 + 6.0, source="sim")
    check_log(log)
    with pytest.raises(LogError, match=r"^sim: row 0, 'u2': u2 = 11 V is a valve voltage outside"):
        check_log(bad)


# --------------------------------------------------------------------------------------------
# RigLog construction


def test_riglog_checks_fields_by_name():
    log = paper_log(4)
    with pytest.raises(ValueError, match=r"RigLog\.z must be a 1-D float64"):
        RigLog(log.t, log.z.astype(np.float32), log.p1, log.p2, log.u1, log.u2)
    with pytest.raises(ValueError, match=r"RigLog\.p2 must be a 1-D float64"):
        RigLog(log.t, log.z, log.p1, log.p2.reshape(2, 2), log.u1, log.u2)
    with pytest.raises(ValueError, match=r"RigLog\.u2 has 3 samples, RigLog\.t has 4"):
        RigLog(log.t, log.z, log.p1, log.p2, log.u1, log.u2[:3])
    with pytest.raises(ValueError, match=r"RigLog\.v must be"):
        RigLog(log.t, log.z, log.p1, log.p2, log.u1, log.u2, v=[0.0] * 4)
    with pytest.raises(ValueError, match=r"RigLog\.extra\['x'\] has 2 samples"):
        RigLog(log.t, log.z, log.p1, log.p2, log.u1, log.u2, extra={"x": np.zeros(2)})
    with pytest.raises(ValueError, match=r"RigLog\.extra key 'p1_kPa' names a quantity"):
        RigLog(log.t, log.z, log.p1, log.p2, log.u1, log.u2, extra={"p1_kPa": np.zeros(4)})
    with pytest.raises(ValueError, match=r"RigLog\.meta\['a'\] = 'x\\ny' is not a one-line"):
        RigLog(log.t, log.z, log.p1, log.p2, log.u1, log.u2, meta={"a": "x\ny"})
    with pytest.raises(ValueError, match=r"RigLog\.meta key 'a:b' cannot be written"):
        RigLog(log.t, log.z, log.p1, log.p2, log.u1, log.u2, meta={"a:b": "x"})
    with pytest.raises(ValueError, match=r"RigLog\.Tc needs at least 2 samples"):
        _ = paper_log(1).Tc


# --------------------------------------------------------------------------------------------
# Refusals: one test per kind


def test_refuses_unreadable_file(tmp_path):
    path = tmp_path / "missing.csv"
    with pytest.raises(LogError, match=re.escape(str(path)) + ": cannot read the file"):
        read_log(path)


def test_refuses_non_utf8(tmp_path):
    path = tmp_path / "latin1.csv"
    path.write_bytes(b"# note: ok\n# place: M\xfcnchen\n" + b"t_s\n")
    with pytest.raises(LogError, match=where(path, 2) + "not UTF-8 text"):
        read_log(path)


def test_refuses_malformed_metadata(tmp_path):
    path = csv_file(tmp_path, meta=["# Tc_s: 0.001", "# just some words"])
    with pytest.raises(LogError, match=where(path, 2) + "metadata line .* is not '# key: value'"):
        read_log(path)


def test_refuses_repeated_metadata_key(tmp_path):
    path = csv_file(tmp_path, meta=["# Tc_s: 0.001", "# Tc_s: 0.002"])
    with pytest.raises(LogError, match=where(path, 2) + "metadata key 'Tc_s' repeats line 1"):
        read_log(path)


def test_refuses_file_without_header(tmp_path):
    path = tmp_path / "empty.csv"
    path.write_text("# Tc_s: 0.001\n\n", encoding="utf-8")
    with pytest.raises(LogError, match=where(path, 3) + "no header row"):
        read_log(path)


def test_refuses_unnamed_column(tmp_path):
    path = csv_file(tmp_path, [r + [""] for r in rows()], HEADER + [""])
    with pytest.raises(LogError, match=re.escape(f"{path}: line 1, column 7: column has no name")):
        read_log(path)


def test_refuses_duplicate_column(tmp_path):
    path = csv_file(tmp_path, [r + ["0.03"] for r in rows()], HEADER + ["z_m"])
    with pytest.raises(LogError, match=where(path, 1, 7, "z_m") + r"duplicate column \(also col"):
        read_log(path)


def test_refuses_two_columns_for_one_quantity(tmp_path):
    path = csv_file(tmp_path, [r + ["230"] for r in rows()], HEADER + ["p1_kPa"])
    with pytest.raises(LogError, match=where(path, 1, 7, "p1_kPa") + "a second column for 'p1'"):
        read_log(path)


@pytest.mark.parametrize(
    ("name", "reason"),
    [
        ("p1_psi", "unknown unit 'psi' for 'p1'; expected p1_MPa or p1_kPa or p1_Pa or p1_bar$"),
        ("p1_mpa", r"unknown unit 'mpa' .*did you mean 'p1_MPa'\? units are case-sensitive"),
    ],
)
def test_refuses_unknown_unit(tmp_path, name, reason):
    header = [name if h == "p1_MPa" else h for h in HEADER]
    path = csv_file(tmp_path, header=header)
    with pytest.raises(LogError, match=where(path, 1, 3, name) + reason):
        read_log(path)


def test_refuses_known_quantity_without_unit(tmp_path):
    header = ["t"] + HEADER[1:]
    path = csv_file(tmp_path, header=header)
    with pytest.raises(LogError, match=where(path, 1, 1, "t") + "'t' has no unit; expected t_s or"):
        read_log(path)


def test_refuses_contact_with_a_unit(tmp_path):
    path = csv_file(tmp_path, [r + ["0"] for r in rows()], HEADER + ["contact_bool"])
    with pytest.raises(LogError, match=where(path, 1, 7, "contact_bool") + "'contact' is dimens"):
        read_log(path)


def test_refuses_missing_required_column(tmp_path):
    header = [h for h in HEADER if h != "u2_V"]
    path = csv_file(tmp_path, [r[:-1] for r in rows()], header, meta=["# Tc_s: 0.001"])
    with pytest.raises(
        LogError, match=where(path, 2) + r"missing required column u2 \(one of u2_V"
    ):
        read_log(path)


def test_refuses_ragged_row(tmp_path):
    body = rows()
    body[2].append("1")
    path = csv_file(tmp_path, body)
    with pytest.raises(LogError, match=where(path, 4) + r"7 cells, the header \(line 1\) has 6"):
        read_log(path)


def test_refuses_blank_line_among_rows(tmp_path):
    body = rows()
    body.insert(2, [])
    path = csv_file(tmp_path, body)
    with pytest.raises(LogError, match=where(path, 4) + "blank line among the data rows"):
        read_log(path)


def test_refuses_comment_among_rows(tmp_path):
    body = rows()
    body.insert(3, ["# Tc_s: 0.001"])
    path = csv_file(tmp_path, body)
    with pytest.raises(LogError, match=where(path, 5) + "'#' line among the data rows"):
        read_log(path)


def test_refuses_broken_csv_quoting(tmp_path):
    body = rows()
    body[0][0] = '"0.000'
    path = csv_file(tmp_path, body)
    with pytest.raises(LogError, match=where(path, 2) + "not a CSV row"):
        read_log(path)


@pytest.mark.parametrize(
    ("cell", "reason"),
    [
        ("", "empty cell"),
        ("0.23 MPa", "non-numeric cell '0.23 MPa'"),
        ("NaN", "NaN cell 'NaN'"),
        ("-inf", "infinite cell '-inf'"),
        ("1e999", "cell '1e999' is too large"),
        ("0_23", "cell '0_23' is not a plain decimal number"),
    ],
)
def test_refuses_bad_cell(tmp_path, cell, reason):
    body = rows()
    body[1][3] = cell
    path = csv_file(tmp_path, body)
    with pytest.raises(LogError, match=where(path, 3, 4, "p2_MPa") + re.escape(reason)):
        read_log(path)


@pytest.mark.parametrize("n", [0, 1])
def test_refuses_fewer_than_two_rows(tmp_path, n):
    path = csv_file(tmp_path, rows(n))
    with pytest.raises(
        LogError, match=where(path, 1 + n) + f"{n} data rows?; a log needs at least"
    ):
        read_log(path)


def test_refuses_non_increasing_time(tmp_path):
    body = rows(5)
    body[3][0] = body[2][0]
    path = csv_file(tmp_path, body)
    match = where(path, 5, 1, "t_s") + r"time 0.002 s does not increase \(the row before has 0.002"
    with pytest.raises(LogError, match=match):
        read_log(path)


def test_refuses_uneven_time(tmp_path):
    body = rows(6)
    body[4][0] = "0.00402"  # 2 % late; the next step is 2 % short
    header = ["t_ms" if h == "t_s" else h for h in HEADER]
    for r in body:
        r[0] = repr(float(r[0]) * 1e3)
    path = csv_file(tmp_path, body, header)
    match = where(path, 6, 1, "t_ms") + r"uneven time: the step to this row is 1.02 ms"
    with pytest.raises(LogError, match=match):
        read_log(path)


def test_accepts_time_jitter_within_tolerance(tmp_path):
    body = rows(6)
    body[4][0] = "0.004009"  # 0.9 % of the period
    assert len(read_log(csv_file(tmp_path, body))) == 6


def test_refuses_tc_metadata_that_disagrees(tmp_path):
    path = csv_file(tmp_path, meta=["# supply_MPa: 0.52", "# Tc_s: 0.002"])
    match = where(path, 2).removesuffix(": ") + r" \(metadata 'Tc_s'\): Tc_s = 0.002 s disagrees"
    with pytest.raises(LogError, match=match):
        read_log(path)


def test_refuses_tc_metadata_with_a_hint_when_time_looks_like_ms(tmp_path):
    body = rows()
    for k, r in enumerate(body):
        r[0] = str(k)  # milliseconds under a t_s header
    path = csv_file(tmp_path, body, meta=["# Tc_s: 0.001"])
    match = where(path, 1).removesuffix(": ") + r" .*the time column looks like ms, is its header"
    with pytest.raises(LogError, match=match):
        read_log(path)


def test_refuses_tc_metadata_that_is_not_a_number(tmp_path):
    path = csv_file(tmp_path, meta=["# Tc_s: 1 ms"])
    match = where(path, 1).removesuffix(": ") + r" \(metadata 'Tc_s'\): Tc_s must be a number"
    with pytest.raises(LogError, match=match):
        read_log(path)


def test_refuses_position_outside_stroke_with_mm_hint(tmp_path):
    body = rows()
    for r in body:
        r[1] = "30"  # mm under a z_m header
    path = csv_file(tmp_path, body)
    match = where(path, 2, 2, "z_m") + r"z = 30 m is a position outside the stroke .*look like mm"
    with pytest.raises(LogError, match=match):
        read_log(path)


def test_refuses_position_just_past_the_stroke(tmp_path):
    body = rows()
    body[2][1] = "0.2502"  # 0.2 mm past the top stop: more than the encoder tolerance
    path = csv_file(tmp_path, body)
    match = where(path, 4, 2, "z_m") + r"z = 0.2502 m is a position outside the stroke \[0, 0.25\]"
    with pytest.raises(LogError, match=match):
        read_log(path)
    body[2][1] = "0.25005"  # within the tolerance
    assert read_log(csv_file(tmp_path, body)).z[2] == 0.25005


def test_position_check_uses_the_given_stroke(tmp_path):
    body = rows()
    body[1][1] = "0.2"
    path = csv_file(tmp_path, body)
    with pytest.raises(LogError, match=where(path, 3, 2, "z_m") + r".*stroke \[0, 0.1\] m"):
        read_log(path, stroke=0.1)


@pytest.mark.parametrize(
    ("unit", "cells", "hint"),
    [
        ("MPa", ["2.3", "5.2"], r"\(2.3 .. 5.2\) look like bar, not the header's unit"),
        ("MPa", ["230", "520"], r"\(230 .. 520\) look like kPa, not the header's unit"),
        ("kPa", ["230000", "520000"], r"look like Pa, not"),
        ("bar", ["230", "520"], r"look like kPa, not"),
    ],
)
def test_refuses_pressure_in_another_unit_with_a_hint(tmp_path, unit, cells, hint):
    body = rows()
    name = f"p1_{unit}"
    header = [name if h == "p1_MPa" else h for h in HEADER]
    for k, r in enumerate(body):
        r[2] = cells[k % 2]
    path = csv_file(tmp_path, body, header)
    match = where(path, 2, 3, name) + "p1 = .* is a gauge pressure the PSE520 sensor cannot read.*"
    with pytest.raises(LogError, match=match + hint):
        read_log(path)


def test_refuses_pressure_below_vacuum(tmp_path):
    body = rows()
    body[3][3] = "-0.2"
    path = csv_file(tmp_path, body)
    match = where(path, 5, 4, "p2_MPa") + r"p2 = -0.2 MPa \(-200000 Pa\) is a gauge pressure"
    with pytest.raises(LogError, match=match + r"[^;]*$"):  # no unit fits: no hint
        read_log(path)


def test_refuses_voltage_outside_0_to_10(tmp_path):
    body = rows()
    body[2][5] = "10.5"
    path = csv_file(tmp_path, body)
    with pytest.raises(
        LogError, match=where(path, 4, 6, "u2_V") + "u2 = 10.5 V is a valve voltage"
    ):
        read_log(path)
    body[2][5] = "-0.1"
    with pytest.raises(LogError, match=where(path, 4, 6, "u2_V") + "u2 = -0.1 V .*outside 0..10 V"):
        read_log(csv_file(tmp_path, body))


def test_refuses_contact_other_than_0_or_1(tmp_path):
    body = [r + ["0"] for r in rows()]
    body[1][6] = "0.5"
    path = csv_file(tmp_path, body, HEADER + ["contact"])
    with pytest.raises(LogError, match=where(path, 3, 7, "contact") + "contact = 0.5; the touch"):
        read_log(path)


def test_error_messages_are_one_line(tmp_path):
    body = rows()
    body[1][2] = "7"
    path = csv_file(tmp_path, body)
    with pytest.raises(LogError) as info:
        read_log(path)
    assert "\n" not in str(info.value)
    assert isinstance(info.value, ValueError)


_CELL_NOISE = ["", " ", "0_5", "nan", "inf", "1e999", "1.2.3", "+", "e5", '"0.5"', "1e-3", "٣"]


def test_the_fast_reader_reads_as_the_row_by_row_reader(tmp_path, monkeypatch):
    """Random logs written in random ways (units with and without exponents, spaces, quoted
    cells, CRLF, comments and blank lines among the rows, ragged rows, bad cells): the reader
    gives the same arrays to the bit, or the same message, as with its whole-body and
    whole-column paths switched off (``data.log_read``'s row-by-row, cell-by-cell reader)."""
    import data.log_read as lr

    rng = np.random.default_rng(20261222)
    units = {"z": ["m", "mm"], "p1": ["MPa", "kPa", "bar", "Pa"], "p2": ["MPa", "bar"]}
    outcomes = {"same arrays": 0, "same message": 0}
    for case in range(120):
        n = int(rng.integers(2, 40))
        header = ["t_s", f"z_{rng.choice(units['z'])}", f"p1_{rng.choice(units['p1'])}",
                  f"p2_{rng.choice(units['p2'])}", "u1_V", "u2_V"]  # fmt: skip
        scale = {"m": 1, "mm": 1e3, "MPa": 1e-6, "kPa": 1e-3, "bar": 1e-5, "Pa": 1}
        body, faulty = [], rng.random() < 0.6  # the other logs are clean
        for k in range(n):
            z, p1, p2 = 0.1 + 0.01 * rng.random(), 3e5 * (1 + rng.random()), 2e5 + rng.random()
            cells = [f"{k * 1e-3:.6g}", f"{z * scale[header[1][2:]]:.7g}",
                     f"{p1 * scale[header[2][3:]]:.7g}", f"{p2 * scale[header[3][3:]]:.7g}",
                     f"{10 * rng.random():.4f}", f"{10 * rng.random():.4e}"]  # fmt: skip
            if faulty and rng.random() < 0.03:
                cells[int(rng.integers(1, 6))] = str(rng.choice(_CELL_NOISE))
            if faulty and rng.random() < 0.02:
                cells = cells[:-1]
            if rng.random() < 0.05:
                cells[int(rng.integers(0, 6))] = f' "{cells[1]}" '
            body.append(",".join(cells))
            if faulty and rng.random() < 0.01:
                body.append(str(rng.choice(["", "# note", "  "])))
        end = "\r\n" if case % 4 == 0 else "\n"
        text = end.join([f"# case: {case}", ",".join(header), *body]) + end
        path = tmp_path / f"log{case}.csv"
        path.write_bytes(text.encode())

        def read(path=path):
            try:
                log = read_log(path)
            except LogError as e:
                return str(e)
            return [np.asarray(getattr(log, f)) for f in ("t", "z", "p1", "p2", "u1", "u2")]

        fast = read()
        with monkeypatch.context() as m:
            m.setattr(lr, "_column_floats", lambda cells, exp: None)
            m.setattr(lr, "_BODY_SPECIAL", re.compile(r"(?s).*"))  # every body row by row
            slow = read()
        if isinstance(slow, str):
            assert fast == slow, case
            outcomes["same message"] += 1
        else:
            assert not isinstance(fast, str), (case, fast)
            assert all(np.array_equal(a, b) for a, b in zip(fast, slow, strict=True)), case
            outcomes["same arrays"] += 1
    assert min(outcomes.values()) >= 20, outcomes  # both kinds well represented
