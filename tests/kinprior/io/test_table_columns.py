"""The generic tracker table: time units, the column mapping and the units check."""

from __future__ import annotations

import numpy as np
import pytest

from kinprior.cli import main
from kinprior.core.errors import KinpriorInputError
from kinprior.io.table import parse_column_mapping, read_tracks_table, unit_warnings


def _write(path, header: str, rows: list[str]):
    path.write_text("\n".join([header] + rows) + "\n")
    return path


def _straight(n=12, dt_s=0.1, speed=8.0):
    """(times s, x m) of a vehicle at a constant speed."""
    t = np.arange(n) * dt_s
    return t, speed * t


@pytest.mark.parametrize("column,factor", [("timestamp_s", 1.0), ("timestamp_ms", 1e3), ("timestamp_us", 1e6)])
def test_every_time_unit_gives_the_same_track(tmp_path, column, factor):
    t, x = _straight()
    rows = [f"a,{ti * factor:.6f},{xi:.6f},0" for ti, xi in zip(t, x)]
    f = _write(tmp_path / "t.csv", f"track_id,{column},x_m,y_m", rows)
    (track,) = read_tracks_table(f)
    np.testing.assert_allclose(track.timestamps_s, t, atol=1e-9)
    assert unit_warnings([track]) == []


def test_nanoseconds_keep_unix_precision(tmp_path):
    t0 = 1_700_000_000_123_456_789
    rows = [f"a,{t0 + k * 100_000_000},{k * 0.8},0" for k in range(5)]
    (track,) = read_tracks_table(_write(tmp_path / "t.csv", "track_id,timestamp_ns,x_m,y_m", rows))
    np.testing.assert_allclose(np.diff(track.timestamps_s), 0.1, atol=1e-6)


def test_milliseconds_given_as_seconds_are_flagged_with_the_fix(tmp_path):
    t, x = _straight()
    rows = [f"a,{ti * 1e3:.3f},{xi:.6f},0" for ti, xi in zip(t, x)]  # ms in a seconds column
    f = _write(tmp_path / "t.csv", "track_id,timestamp_s,x_m,y_m", rows)
    warnings = unit_warnings(read_tracks_table(f))
    assert len(warnings) == 1 and "100 s" in warnings[0] and "timestamp_ms" in warnings[0]


def test_an_implausible_speed_is_flagged(tmp_path):
    t, x = _straight(speed=8.0)
    rows = [f"a,{ti:.3f},{xi * 1000:.6f},0" for ti, xi in zip(t, x)]  # millimetres as metres: 8,000 m/s
    f = _write(tmp_path / "t.csv", "track_id,timestamp_s,x_m,y_m", rows)
    (text,) = unit_warnings(read_tracks_table(f))
    assert "8e+03 m/s" in text and "metres" in text


def test_the_column_mapping_reads_a_foreign_table(tmp_path, capsys):
    t, x = _straight()
    rows = [f"7,{ti * 1e3:.1f},{xi:.4f},1.5,Car" for ti, xi in zip(t, x)]
    f = _write(tmp_path / "mine.csv", "ID,time,X,Y,kind", rows)
    mapping = parse_column_mapping("track_id=ID, timestamp_ms=time,x_m=X,y_m=Y,object_class=kind")
    assert mapping == {"track_id": "ID", "timestamp_ms": "time", "x_m": "X", "y_m": "Y", "object_class": "kind"}
    (track,) = read_tracks_table(f, columns=mapping)
    assert track.track_id == "7" and track.object_class == "vehicle"
    np.testing.assert_allclose(track.positions_m[:, 1], 1.5)
    code = main(["describe", str(f), "--columns", "track_id=ID,timestamp_ms=time,x_m=X,y_m=Y", "--format", "csv"])
    out = capsys.readouterr()
    assert code == 0 and out.out.count("\n") >= 2 and "note:" not in out.err
    # without the mapping: exit 2 and the missing columns named
    assert main(["describe", str(f)]) == 2
    assert "missing column(s) track_id" in capsys.readouterr().err


@pytest.mark.parametrize(
    "spec,fragment",
    [
        ("track_id", "STANDARD=COLUMN"),
        ("speed=V", "'speed' is not a table column"),
        ("x_m=X,x_m=Y", "mapped twice"),
    ],
)
def test_bad_column_mappings_name_the_problem(spec, fragment):
    with pytest.raises(KinpriorInputError, match=fragment):
        parse_column_mapping(spec)


def test_mapping_to_a_missing_or_clashing_column_is_refused(tmp_path, capsys):
    f = _write(tmp_path / "t.csv", "track_id,timestamp_s,x_m,y_m,X", ["a,0,0,0,1", "a,0.1,1,0,2"])
    assert main(["describe", str(f), "--columns", "x_m=nope"]) == 2
    assert "'nope', which is not a column" in capsys.readouterr().err
    assert main(["describe", str(f), "--columns", "x_m=X"]) == 2
    assert "has a column x_m too" in capsys.readouterr().err


def test_columns_on_a_format_that_is_not_a_table_is_refused(tmp_path, capsys):
    folder = tmp_path / "label_02"
    folder.mkdir()
    f = folder / "0000.txt"
    f.write_text("0 1 Car 0 0 0 0 0 10 10 1.5 1.6 4.0 1.0 1.5 10.0 0.0\n")
    assert main(["describe", str(f), "--columns", "x_m=X"]) == 2
    assert "--columns applies to tracker tables" in capsys.readouterr().err
