"""Every way the server says no, as a SpectravolError with its status, code and field."""

from __future__ import annotations

import pickle
import socket
from typing import Any, Callable, Optional

import numpy as np
import pytest

import spectravol
from conftest import MAX_DIM, MAX_JSON_BYTES, MAX_UPLOAD_BYTES, MAX_WIDTH
from support import marker_volume


def fails(
    call: Callable[[], Any], status: Optional[int], code: str, field: Optional[str] = None
) -> spectravol.SpectravolError:
    with pytest.raises(spectravol.SpectravolError) as info:
        call()
    e = info.value
    assert (e.status, e.code, e.field) == (status, code, field), repr(e)
    assert e.message, "every error has a message"
    return e


# -- datasets ---------------------------------------------------------------------------------------------------


def test_unknown_dataset(client: spectravol.Client) -> None:
    fails(lambda: client.dataset("no-such"), 404, "dataset_not_found", "id")
    fails(lambda: client.delete("no-such"), 404, "dataset_not_found", "id")
    fails(lambda: client.render("no-such", width=8, height=8), 404, "dataset_not_found", "dataset")


def test_builtins_cannot_be_deleted(client: spectravol.Client) -> None:
    fails(lambda: client.delete("cube"), 403, "builtin_dataset", "id")


def test_upload_parameters(client: spectravol.Client) -> None:
    a = marker_volume(0, 9, np.uint8)
    fails(lambda: client.upload(a, 1.0, name="bad\u202ename"), 422, "invalid_value", "name")
    fails(lambda: client.upload(a, 1.0, name="x" * 129), 422, "invalid_value", "name")
    fails(lambda: client.upload(a, 1.0, name="   "), 422, "invalid_value", "name")
    fails(lambda: client.upload(a, 1.0, units="u" * 33), 422, "invalid_value", "units")
    fails(lambda: client.upload(a, (1, 0, 1)), 422, "out_of_range", "spacing")
    fails(lambda: client.upload(a, (1, -2, 1)), 422, "out_of_range", "spacing")
    fails(lambda: client.upload(a, float("nan")), 422, "not_finite", "spacing")
    fails(lambda: client.upload(np.zeros((1, 1, MAX_DIM + 1), np.uint8), 1.0), 422, "out_of_range", "dims")


def test_non_finite_voxels(client: spectravol.Client) -> None:
    a = marker_volume(0.0, 1.0, np.float32)
    a[1, 2, 3] = np.nan
    e = fails(lambda: client.upload(a, 1.0), 422, "not_finite", "body")
    assert "NaN" in e.message
    a[1, 2, 3] = np.inf
    fails(lambda: client.upload(a.astype(np.float64), 1.0), 422, "not_finite", "body")


def test_too_large(client: spectravol.Client) -> None:
    # Raw: refused from dims x dtype, before the body is read.
    n = int(np.ceil((MAX_UPLOAD_BYTES + 1) / (64 * 64)))
    fails(lambda: client.upload(np.zeros((n, 64, 64), np.uint8), 1.0), 413, "payload_too_large")
    # A file: refused from its length.
    fails(
        lambda: client.request(
            "POST",
            "/api/v1/datasets",
            params={"name": "big", "format": "nifti"},
            content=bytes(MAX_UPLOAD_BYTES + 1),
            headers={"content-type": "application/octet-stream"},
        ),
        413,
        "payload_too_large",
    )
    # Render bodies over --max-json-bytes.
    points = [{"value": float(i), "rgb": [0.5, 0.5, 0.5], "alpha": 0.5} for i in range(MAX_JSON_BYTES // 40)]
    fails(
        lambda: client.render("cube", width=8, height=8, transfer_function={"points": points}),
        413,
        "payload_too_large",
    )


def test_body_length_mismatch(client: spectravol.Client) -> None:
    fails(
        lambda: client.request(
            "POST",
            "/api/v1/datasets",
            params={"name": "short", "dims": "4,4,4", "dtype": "u8"},
            content=bytes(63),
            headers={"content-type": "application/octet-stream"},
        ),
        400,
        "length_mismatch",
        "body",
    )


def test_bad_files(client: spectravol.Client, tmp_path: Any) -> None:
    bad = tmp_path / "broken.nii"
    bad.write_bytes(b"not a nifti file at all" * 20)
    fails(lambda: client.upload_file(bad), 422, "invalid_file", "body")
    nrrd = tmp_path / "broken.nrrd"
    nrrd.write_bytes(b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 4\nencoding: raw\n\n" + bytes(16))
    e = fails(lambda: client.upload_file(nrrd), 422, "invalid_file", "body")
    assert "sizes" in e.message, "the message names the header field"
    dcm = tmp_path / "broken.dcm"
    dcm.write_bytes(bytes(128) + b"DICM" + bytes(64))
    fails(lambda: client.upload_file(dcm), 422, "invalid_file", "body")


# -- renders ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs,status,code,field",
    [
        ({"width": 0}, 422, "out_of_range", "width"),
        ({"width": MAX_WIDTH + 1}, 422, "out_of_range", "width"),
        ({"height": -1}, 422, "invalid_value", "height"),
        ({"width": "wide"}, 422, "invalid_value", "width"),
        ({"camera": spectravol.Orbit(elevation_deg=95)}, 422, "out_of_range", "camera.elevation_deg"),
        ({"camera": spectravol.Orbit(distance=0)}, 422, "out_of_range", "camera.distance"),
        ({"camera": spectravol.LookAt(eye=(0, 0, 5), target=(0, 0, 5))}, 422, "invalid_value", "camera.target"),
        ({"camera": {"azimuth_deg": 1, "elevation_deg": 2}}, 422, "missing_field", "camera.distance"),
        ({"mode": "holographic"}, 422, "invalid_value", "mode"),
        ({"step": 0}, 422, "out_of_range", "step"),
        ({"bands": 65}, 422, "out_of_range", "bands"),
        ({"format": "gif"}, 422, "invalid_value", "format"),
        ({"quality": 50}, 422, "invalid_value", "quality"),
        ({"format": "jpeg", "quality": 0}, 422, "out_of_range", "quality"),
        ({"renderer": "tpu"}, 422, "invalid_value", "renderer"),
        ({"background": [1, -1, 0]}, 422, "out_of_range", "background"),
        ({"transfer_function": {"points": []}}, 422, "out_of_range", "transfer_function.points"),
        (
            {"transfer_function": {"points": [{"value": 0, "rgb": [1, 1, 1], "alpha": 2}]}},
            422,
            "out_of_range",
            "transfer_function.points[0].alpha",
        ),
        ({"materials": {"points": [{"value": 0, "material": ""}]}}, 422, "invalid_value", "materials.points[0].material"),
        ({"colour": "red"}, 422, "unknown_field", "colour"),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_render_fields(client: spectravol.Client, kwargs: Any, status: int, code: str, field: str) -> None:
    args = {"width": 16, "height": 16, **kwargs}
    fails(lambda: client.render("cube", **args), status, code, field)


def test_dataset_dependent_render_errors(client: spectravol.Client) -> None:
    ds = client.upload(marker_volume(0, 9, np.uint8), 1.0, name="no materials")
    try:
        # Uploads have no default materials: the spectral modes derive them from the transfer function.
        client.render(ds, width=8, height=8, mode="spectral")
        fails(lambda: client.render(ds, width=8, height=8, preset="ct-lungs"), 422, "unknown_preset", "preset")
        fails(
            lambda: client.render(
                ds, width=8, height=8, mode="spectral", materials={"points": [{"value": 0, "material": "kryptonite"}]}
            ),
            422,
            "unknown_material",
            "materials.points[0].material",
        )
    finally:
        client.delete(ds)


def test_raw_requests(client: spectravol.Client) -> None:
    """What the typed methods never send, through Client.request."""
    fails(
        lambda: client.request(
            "POST", "/api/v1/render", content=b'{"dataset": "cube", ', headers={"content-type": "application/json"}
        ),
        400,
        "malformed_json",
    )
    fails(
        lambda: client.request("POST", "/api/v1/render", content=b"{}", headers={"content-type": "text/plain"}),
        415,
        "unsupported_media_type",
    )
    fails(lambda: client.request("PUT", "/api/v1/render"), 405, "method_not_allowed")
    fails(lambda: client.request("GET", "/api/v2/render"), 404, "no_route")
    fails(
        lambda: client.request("GET", "/api/v1/render", params={"dataset": "cube", "width": 8, "height": 8, "zoom": 2}),
        422,
        "unknown_field",
        "zoom",
    )
    fails(
        lambda: client.request("GET", "/api/v1/render?dataset=cube&dataset=head&width=8&height=8"),
        400,
        "duplicate_parameter",
        "dataset",
    )


# -- the client's side ------------------------------------------------------------------------------------------


def test_connection_refused() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # Nothing listens there now.
    with spectravol.Client(f"http://127.0.0.1:{port}", timeout=5) as c:
        e = fails(c.health, None, "connection_error")
    assert e.__cause__ is not None


def test_upload_file_refusals(client: spectravol.Client, tmp_path: Any) -> None:
    (tmp_path / "v.nhdr").write_text("NRRD0004\n")
    with pytest.raises(ValueError, match="detached"):
        client.upload_file(tmp_path / "v.nhdr")
    (tmp_path / "v.xyz").write_bytes(b"?")
    with pytest.raises(ValueError, match="format="):
        client.upload_file(tmp_path / "v.xyz")
    with pytest.raises(ValueError, match="format must be"):
        client.upload_file(tmp_path / "v.xyz", format="analyze")
    with pytest.raises(FileNotFoundError):
        client.upload_file(tmp_path / "missing.nii")
    (tmp_path / "empty-series").mkdir()
    with pytest.raises(ValueError, match="no DICOM files"):
        client.upload_file(tmp_path / "empty-series")


def test_the_error_is_one_type_with_its_fields() -> None:
    e = spectravol.SpectravolError(422, "out_of_range", "`width` must be in 1..=4096", "width", retry_after=None)
    assert str(e) == "422 out_of_range: `width` must be in 1..=4096 (field width)"
    assert isinstance(e, Exception)
    again = pickle.loads(pickle.dumps(e))
    assert (again.status, again.code, again.message, again.field) == (422, "out_of_range", e.message, "width")
