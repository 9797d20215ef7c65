"""MERL .binary reader and writer (DESIGN §1.1), against files built byte by byte here."""

import dataclasses
import hashlib
import math
import struct

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.io.merl import read_merl, write_merl

N_CH = 90 * 90 * 180
SCALE = (1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0)
FILE_SIZE = 12 + 3 * N_CH * 8


def header(dims=(90, 90, 180), order="<"):
    return struct.pack(f"{order}3i", *dims)


def flat_offset(ih, jd, kp, c):
    """Position in the file's float64 array, written out from DESIGN §1.1."""
    return c * N_CH + kp + 180 * jd + 16200 * ih


def horizon_ok(convention="centre"):
    """(90, 90, 180) closed-form horizon test at the bin angles, independent of the package."""
    off = 0.5 if convention == "centre" else 0.0
    th = (math.pi / 2) * ((np.arange(90) + off) / 90) ** 2
    td = (np.arange(90) + off) * (math.pi / 2) / 90
    pd = (np.arange(180) + off) * math.pi / 180
    a = np.cos(th)[:, None, None] * np.cos(td)[None, :, None]
    b = np.sin(th)[:, None, None] * np.sin(td)[None, :, None] * np.cos(pd)[None, None, :]
    return (a - b > 0) & (a + b > 0)


# Chosen places (i_θh, i_θd, i_φd, channel) above the horizon and values; the same bin in
# different channels carries different values to pin the channel order.
CHOSEN = [
    (0, 0, 0, 0, 1.0),
    (0, 0, 0, 1, 2.0),
    (0, 0, 0, 2, 3.0),
    (3, 17, 5, 1, 1234.5),
    (45, 30, 170, 2, 0.125),
    (89, 0, 90, 0, 7.0),
    (10, 80, 179, 2, 42.0),
    (1, 2, 3, 0, 0.0),  # zero is a valid measurement
]


@pytest.fixture
def hand_built(tmp_path):
    flat = np.full(3 * N_CH, -1.0)
    for ih, jd, kp, c, v in CHOSEN:
        flat[flat_offset(ih, jd, kp, c)] = v
    path = tmp_path / "hand.binary"
    data = header() + flat.astype("<f8").tobytes()
    path.write_bytes(data)
    return path, data


def test_file_size_constant(hand_built):
    path, data = hand_built
    assert len(data) == FILE_SIZE == 34_992_012


def test_hand_built_values_land_at_their_places(hand_built):
    path, data = hand_built
    t = read_merl(path)
    assert t.values.shape == (90, 90, 180, 3) and t.values.dtype == np.float64
    for ih, jd, kp, c, v in CHOSEN:
        assert t.values[ih, jd, kp, c] == v * SCALE[c]
        assert t.mask[ih, jd, kp, c]
    assert int(t.mask.sum()) == len(CHOSEN)
    assert np.count_nonzero(t.values) == len([e for e in CHOSEN if e[4] != 0])
    assert t.provenance["kind"] == "merl"
    assert t.provenance["path"] == str(path.resolve())
    assert t.provenance["sha256"] == hashlib.sha256(data).hexdigest()
    assert t.provenance["n_missing"] == 3 * N_CH - len(CHOSEN)
    assert t.raw.shape == (3, 90, 90, 180)
    assert t.convention == "centre"


def test_raw_round_trip_byte_for_byte(hand_built, tmp_path):
    path, data = hand_built
    out = tmp_path / "again.binary"
    write_merl(out, read_merl(path))
    assert out.read_bytes() == data


def test_random_file_round_trip_byte_for_byte(tmp_path):
    rng = np.random.default_rng(0)
    flat = rng.lognormal(0.0, 3.0, 3 * N_CH)
    flat[rng.random(flat.size) < 0.2] = -1.0
    flat[:5] = [5e-324, 1e300, -0.0, -2.5, 1.0 / 3.0]  # denormal, huge, -0, other negative
    data = header() + flat.astype("<f8").tobytes()
    src = tmp_path / "src.binary"
    src.write_bytes(data)
    out = tmp_path / "out.binary"
    write_merl(out, read_merl(src))
    assert out.read_bytes() == data


def test_write_read_write_from_values(tmp_path):
    rng = np.random.default_rng(1)
    values = rng.lognormal(-2.0, 1.0, (90, 90, 180, 3))
    mask = np.broadcast_to(horizon_ok()[..., None], values.shape) & (rng.random(values.shape) > 0.1)
    table = BRDFTable(values=np.where(mask, values, 0.0), mask=mask)
    first, second = tmp_path / "a.binary", tmp_path / "b.binary"
    write_merl(first, table)
    back = read_merl(first)
    write_merl(second, back)
    assert first.read_bytes() == second.read_bytes()
    np.testing.assert_array_equal(back.mask, mask)
    np.testing.assert_allclose(back.values, table.values, rtol=1e-15, atol=0)
    # masked entries are stored as -1.0, valid ones as value / scale
    raw = np.frombuffer(first.read_bytes(), dtype="<f8", offset=12)
    ih, jd, kp = 7, 11, 13
    for c in range(3):
        v = raw[flat_offset(ih, jd, kp, c)]
        if mask[ih, jd, kp, c]:
            assert math.isclose(v * SCALE[c], values[ih, jd, kp, c], rel_tol=1e-15)
        else:
            assert v == -1.0
    assert np.count_nonzero(raw == -1.0) == int((~mask).sum())


def test_stale_raw_is_not_written(hand_built, tmp_path):
    path, _ = hand_built
    t = read_merl(path)
    doubled = dataclasses.replace(t, values=2.0 * t.values)
    out = tmp_path / "doubled.binary"
    write_merl(out, doubled)
    back = read_merl(out)
    for ih, jd, kp, c, v in CHOSEN:
        assert math.isclose(back.values[ih, jd, kp, c], 2.0 * v * SCALE[c], rel_tol=1e-15)


def test_nonnegative_values_below_the_horizon_are_masked(tmp_path):
    flat = np.full(3 * N_CH, 0.5)  # every bin "measured"
    path = tmp_path / "all.binary"
    path.write_bytes(header() + flat.tobytes())
    for convention in ("centre", "lower"):
        t = read_merl(path, convention=convention)
        ok = horizon_ok(convention)
        for c in range(3):
            np.testing.assert_array_equal(t.mask[..., c], ok)
        assert t.provenance["n_horizon_masked"] == 3 * int((~ok).sum())
        assert t.convention == convention
    # the lower convention keeps more bins than the centres
    assert horizon_ok("lower").sum() > horizon_ok("centre").sum()


def test_nonfinite_refused_with_count_and_first_location(tmp_path):
    flat = np.full(3 * N_CH, 1.0)
    flat[flat_offset(5, 6, 7, 1)] = np.nan
    flat[flat_offset(50, 1, 2, 0)] = np.inf  # first in file order (channel R)
    flat[flat_offset(2, 3, 4, 2)] = -np.inf
    path = tmp_path / "nan.binary"
    path.write_bytes(header() + flat.tobytes())
    with pytest.raises(BadInput) as e:
        read_merl(path)
    msg = str(e.value)
    assert str(path) in msg and "3 non-finite" in msg
    assert "(50, 1, 2, R)" in msg and "--allow-nonfinite" in msg
    t = read_merl(path, allow_nonfinite=True)
    assert t.provenance["n_nonfinite"] == 3
    for ih, jd, kp, c in ((5, 6, 7, 1), (50, 1, 2, 0), (2, 3, 4, 2)):
        assert not t.mask[ih, jd, kp, c] and t.values[ih, jd, kp, c] == 0.0
    assert np.all(np.isfinite(t.values))
    assert t.mask[5, 6, 7, 0] and t.values[5, 6, 7, 0] == SCALE[0]


@pytest.mark.parametrize(
    ("name", "make", "phrase"),
    [
        ("empty", lambda full: b"", "empty file"),
        ("short-header", lambda full: full[:7], "truncated"),
        ("truncated", lambda full: full[:-8], "truncated"),
        ("trailing", lambda full: full + b"\0" * 5, "5 trailing bytes"),
        ("dims", lambda full: header((90, 90, 90)) + full[12:], "wrong header dims (90, 90, 90)"),
        ("big-endian", lambda full: header(order=">") + full[12:], "big-endian header"),
    ],
)
def test_bad_files(tmp_path, name, make, phrase):
    full = header() + np.full(3 * N_CH, 1.0).tobytes()
    path = tmp_path / f"{name}.binary"
    path.write_bytes(make(full))
    with pytest.raises(BadInput) as e:
        read_merl(path)
    msg = str(e.value)
    assert phrase in msg and str(path) in msg and "\n" not in msg


def test_missing_and_directory(tmp_path):
    with pytest.raises(BadInput, match="no such file"):
        read_merl(tmp_path / "absent.binary")
    with pytest.raises(BadInput, match="is a directory"):
        read_merl(tmp_path)


def test_unknown_convention(hand_built):
    with pytest.raises(BadInput, match="convention"):
        read_merl(hand_built[0], convention="middle")


def test_writer_refuses_bad_tables_and_writes_nothing(tmp_path):
    values = np.ones((90, 90, 180, 3))
    mask = np.ones_like(values, dtype=bool)
    bad = values.copy()
    bad[1, 2, 3, 0] = -0.5
    with pytest.raises(BadInput, match="negative or non-finite"):
        write_merl(tmp_path / "x.binary", BRDFTable(values=bad, mask=mask))
    bad[1, 2, 3, 0] = np.nan
    with pytest.raises(BadInput, match="negative or non-finite"):
        write_merl(tmp_path / "x.binary", BRDFTable(values=bad, mask=mask))
    with pytest.raises(BadInput, match="shape"):
        write_merl(tmp_path / "x.binary", BRDFTable(values=values[:10], mask=mask[:10]))
    with pytest.raises(BadInput, match="does not exist"):
        write_merl(tmp_path / "no" / "x.binary", BRDFTable(values=values, mask=mask))
    assert list(tmp_path.iterdir()) == []
    # a NaN under a False mask is fine: masked entries are written as -1
    bad_mask = mask.copy()
    bad_mask[1, 2, 3, 0] = False
    write_merl(tmp_path / "ok.binary", BRDFTable(values=bad, mask=bad_mask))
    assert (tmp_path / "ok.binary").stat().st_size == FILE_SIZE
