"""Round trips of numpy volumes: every dtype, every memory layout and axis order, checked against what the server
reports (dims, dtype, value ranges, histogram) and, where it matters, against renders that show where the voxels
went (support.assert_marker_renders)."""

from __future__ import annotations

from typing import Any, Iterator, List, Optional

import numpy as np
import pytest

import spectravol
from spectravol.arrays import prepare_raw
from support import MARKER_SHAPE, assert_marker_renders, marker_volume

NZ, NY, NX = MARKER_SHAPE
MARKER_VOXELS = (NZ // 2) * (NY // 2) * (NX - NX // 2)
TOTAL = NX * NY * NZ


@pytest.fixture
def uploaded(client: spectravol.Client) -> Iterator[List[str]]:
    """Ids to delete after the test."""
    ids: List[str] = []
    yield ids
    for i in ids:
        try:
            client.delete(i)
        except spectravol.SpectravolError:
            pass


def upload(client: spectravol.Client, ids: List[str], array: Any, **kw: Any) -> spectravol.DatasetInfo:
    kw.setdefault("spacing", 1.0)
    ds = client.upload(array, **kw)
    ids.append(ds["id"])
    return ds


def check_meta(
    ds: spectravol.DatasetInfo, dtype: str, lo: float, hi: float, value_range: Optional[List[float]] = None
) -> None:
    assert ds["dims"] == [NX, NY, NZ], "dims are X, Y, Z: the array's last axis is x"
    assert ds["dtype"] == dtype
    assert ds["data_range"] == pytest.approx([lo, hi], rel=1e-6, abs=1e-6)
    if value_range is not None:
        assert ds["value_range"] == pytest.approx(value_range, rel=1e-6)
    # The values arrived as values: the marker's voxels in one bin, the rest in another.
    hist = np.array(ds["histogram"])
    assert hist.sum() == TOTAL
    assert sorted(hist[hist > 0].tolist()) == sorted([MARKER_VOXELS, TOTAL - MARKER_VOXELS])


# (numpy dtype, lo, hi, server dtype, server value_range or None for "the data's range", render it)
DTYPE_CASES = [
    ("uint8", 10, 200, "u8", [0, 255], True),
    ("uint16", 1000, 60000, "u16", [0, 65535], False),
    ("<u2", 1000, 60000, "u16", [0, 65535], False),
    (">u2", 1000, 60000, "u16", [0, 65535], True),
    ("int16", -30000, 20000, "i16", [-32768, 32767], True),
    (">i2", -30000, 20000, "i16", [-32768, 32767], False),
    ("float32", -1.5, 2.5, "f32", None, False),
    (">f4", -1.5, 2.5, "f32", None, False),
    ("bool", False, True, "u8", [0, 255], False),
    ("int8", -100, 100, "i16", [-32768, 32767], False),
    ("float16", -0.5, 0.75, "f32", None, False),
    ("float64", -1000.25, 2500.5, "f32", None, True),
    ("int32", 3, 250, "u8", [0, 255], False),
    ("int32", -5, 1000, "i16", [-32768, 32767], False),
    ("uint32", 0, 60000, "u16", [0, 65535], False),
    ("int64", -1_000_000, 1_000_000, "f32", None, True),
    ("uint64", 0, 2**40, "f32", None, False),
]


@pytest.mark.parametrize(
    "np_dtype,lo,hi,server_dtype,value_range,render",
    DTYPE_CASES,
    ids=[f"{c[0]}-{c[3]}" for c in DTYPE_CASES],
)
def test_dtype_round_trip(
    client: spectravol.Client,
    uploaded: List[str],
    np_dtype: str,
    lo: float,
    hi: float,
    server_dtype: str,
    value_range: Optional[List[float]],
    render: bool,
) -> None:
    a = marker_volume(lo, hi, np_dtype)
    assert a.dtype == np.dtype(np_dtype)
    ds = upload(client, uploaded, a, name=f"dtype {np_dtype}")
    check_meta(ds, server_dtype, float(lo), float(hi), value_range if value_range is not None else [lo, hi])
    # The listing agrees with the upload's answer.
    listed = {d["id"]: d for d in client.datasets()}[ds["id"]]
    assert listed["dims"] == ds["dims"] and listed["dtype"] == server_dtype and listed["builtin"] is False
    if render:
        assert_marker_renders(client, ds, float(lo), float(hi))


def layouts() -> List[Any]:
    a = marker_volume(10, 200, np.uint8)
    big = np.zeros((NZ * 2, NY * 3, NX * 2), np.uint8)
    big[1::2, ::3, ::2] = a
    strided = big[1::2, ::3, ::2]
    reversed_view = a[::-1, ::-1, ::-1].copy()[::-1, ::-1, ::-1]
    cases = [
        pytest.param(np.asfortranarray(a), "zyx", id="fortran-order"),
        pytest.param(strided, "zyx", id="strided-view"),
        pytest.param(reversed_view, "zyx", id="negative-strides"),
        pytest.param(a.T, "xyz", id="transposed-view-xyz"),
        pytest.param(np.ascontiguousarray(a.T), "xyz", id="c-order-xyz"),
        pytest.param(np.ascontiguousarray(a.transpose(1, 2, 0)), "yxz", id="c-order-yxz"),
        pytest.param(np.asfortranarray(a.transpose(2, 0, 1)), "XZY", id="fortran-order-xzy"),
    ]
    assert not strided.flags.c_contiguous and not strided.flags.f_contiguous
    assert reversed_view.strides[0] < 0
    for p in cases:
        arr, axes = p.values
        # Each case holds the same voxels: indexed in `axes` order, they are `a`.
        order = [axes.lower().index(c) for c in "zyx"]
        assert np.array_equal(np.transpose(arr, order), a)
    return cases


@pytest.mark.parametrize("array,axes", layouts())
def test_layouts_and_axis_orders(client: spectravol.Client, uploaded: List[str], array: Any, axes: str) -> None:
    ds = upload(client, uploaded, array, axes=axes, name=f"layout {axes}")
    check_meta(ds, "u8", 10, 200, [0, 255])
    assert_marker_renders(client, ds, 10, 200)


def test_a_wrong_axis_order_shows(client: spectravol.Client, uploaded: List[str]) -> None:
    """The render check has teeth: an [x, y, z] array sent as if it were [z, y, x] fails it."""
    a = marker_volume(10, 200, np.uint8)
    ds = upload(client, uploaded, np.ascontiguousarray(a.T), name="wrong order")  # axes left at "zyx"
    assert ds["dims"] == [NZ, NY, NX]
    with pytest.raises(AssertionError):
        assert_marker_renders(client, ds, 10, 200)


def test_spacing_is_x_y_z_whatever_the_axes(client: spectravol.Client, uploaded: List[str]) -> None:
    a = marker_volume(10, 200, np.uint8)
    for arr, axes in ((a, "zyx"), (a.T, "xyz")):
        ds = upload(client, uploaded, arr, axes=axes, spacing=(0.5, 1.25, 2.0), name="spacing")
        assert ds["dims"] == [NX, NY, NZ]
        assert ds["spacing"] == pytest.approx([0.5, 1.25, 2.0])
    ds = upload(client, uploaded, a, spacing=0.75)
    assert ds["spacing"] == pytest.approx([0.75] * 3)


def test_name_and_units(client: spectravol.Client, uploaded: List[str]) -> None:
    ds = upload(client, uploaded, marker_volume(-1000, 400, np.int16), name="CT ☃ phantom", units="HU")
    assert ds["name"] == "CT ☃ phantom"
    assert ds["units"] == "HU"
    assert client.dataset(ds["id"])["units"] == "HU"
    default = upload(client, uploaded, marker_volume(0, 1, np.uint8))
    assert default["name"] == "array"


def test_delete(client: spectravol.Client) -> None:
    ds = client.upload(marker_volume(0, 5, np.uint8), 1.0, name="to delete")
    assert ds["id"] in [d["id"] for d in client.datasets()]
    client.delete(ds)  # a dataset mapping works as well as its id
    assert ds["id"] not in [d["id"] for d in client.datasets()]
    with pytest.raises(spectravol.SpectravolError) as e:
        client.dataset(ds["id"])
    assert (e.value.status, e.value.code) == (404, "dataset_not_found")


def test_a_non_native_byte_order_is_sent_as_it_is() -> None:
    big = marker_volume(1000, 60000, ">u2")
    raw = prepare_raw(big)
    assert (raw.dtype, raw.endian) == ("u16", "big")
    assert b"".join(raw.chunks(size=100)) == big.tobytes()
    little = prepare_raw(marker_volume(1000, 60000, "<u2"))
    assert (little.dtype, little.endian) == ("u16", "little")
    assert prepare_raw(marker_volume(1, 2, np.uint8)).endian == "little"


@pytest.mark.parametrize(
    "array,exc,match",
    [
        (np.zeros((2, 2, 2), np.complex64), TypeError, "complex64"),
        (np.zeros((2, 2, 2), object), TypeError, "object"),
        (np.zeros((2, 2, 2), "U3"), TypeError, "U3"),
        (np.zeros((2, 2, 2), "datetime64[s]"), TypeError, "datetime64"),
        (np.zeros((4, 4), np.uint8), ValueError, "3 axes"),
        (np.zeros((0, 4, 4), np.uint8), ValueError, "at least one voxel"),
        (np.full((2, 2, 2), 1e39), ValueError, "float32's range"),
    ],
    ids=["complex", "object", "string", "datetime", "2-d", "empty", "float64-overflow"],
)
def test_arrays_the_server_cannot_take_are_refused_before_sending(array: Any, exc: type, match: str) -> None:
    with pytest.raises(exc, match=match):
        prepare_raw(array)


def test_forced_dtypes() -> None:
    a = marker_volume(3, 250, np.int32)
    assert prepare_raw(a, dtype="u8").data.dtype == np.uint8
    assert prepare_raw(a, dtype="f32").data.dtype == np.float32
    with pytest.raises(ValueError, match="do not fit"):
        prepare_raw(marker_volume(-1, 250, np.int32), dtype="u8")
    with pytest.raises(ValueError, match="whole numbers"):
        prepare_raw(marker_volume(0.5, 2, np.float64), dtype="u16")
    assert prepare_raw(marker_volume(1.0, 2.0, np.float64), dtype="u16").data.dtype == np.uint16
    with pytest.raises(ValueError, match="dtype must be one of"):
        prepare_raw(a, dtype="u32")
    with pytest.raises(ValueError, match="permutation"):
        prepare_raw(a, axes="zyy")
    with pytest.raises(ValueError, match="spacing needs"):
        spectravol.Client("http://127.0.0.1:1").upload(a, spacing=(1, 2))


def test_only_one_copy_at_most() -> None:
    """A C-ordered [z, y, x] array of a server dtype is sent from its own memory."""
    a = marker_volume(1, 2, np.uint16)
    assert np.shares_memory(prepare_raw(a).data, a)
