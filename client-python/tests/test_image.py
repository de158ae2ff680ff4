"""The rendered image object: decoding, metadata from the headers, formats; and the reading endpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import spectravol


def test_png_frame(client: spectravol.Client, tmp_path: Path) -> None:
    img = client.render("cube", width=48, height=32, renderer="cpu", camera=spectravol.Orbit(azimuth_deg=10))
    assert img.format == "png" and img.content_type == "image/png"
    assert img.data.startswith(b"\x89PNG\r\n\x1a\n")
    arr = img.to_numpy()
    assert arr.shape == (32, 48, 3) and arr.dtype == np.uint8
    assert arr.max() > 0, "the cube is visible"
    pil = img.to_pil()
    assert pil.size == (48, 32) and pil.mode == "RGB"
    assert (img.width, img.height) == (48, 32)
    assert img.renderer == "cpu"
    assert img.render_time_ms is not None and img.render_time_ms > 0
    assert img.encode_time_ms is not None and img.encode_time_ms >= 0
    assert img.settings["renderer"] == "cpu"
    assert (img.settings["width"], img.settings["height"]) == (48, 32)
    assert img.settings["mode"] == "rgba" and img.settings["format"] == "png"
    assert img.settings["step"] == 0.5 and img.settings["bands"] == 31
    assert img.cache == "miss" and img.etag
    path = tmp_path / "cube.png"
    img.save(path)
    assert path.read_bytes() == img.data
    assert img._repr_png_() == img.data and img._repr_jpeg_() is None
    assert "png 48x32" in repr(img)

    again = client.render("cube", width=48, height=32, renderer="cpu", camera=spectravol.Orbit(azimuth_deg=10))
    assert again.cache == "hit" and again.etag == img.etag and again.data == img.data


def test_jpeg_and_webp(client: spectravol.Client) -> None:
    jpeg = client.render("cube", width=40, height=24, renderer="cpu", format="jpeg", quality=70)
    assert jpeg.format == "jpeg" and jpeg.data.startswith(b"\xff\xd8")
    assert jpeg.settings["format"] == "jpeg" and jpeg.settings["quality"] == 70
    assert jpeg.to_numpy().shape == (24, 40, 3)
    assert jpeg._repr_jpeg_() == jpeg.data
    webp = client.render("cube", width=40, height=24, renderer="cpu", format="webp")
    assert webp.format == "webp" and webp.data[8:12] == b"WEBP"
    assert "quality" not in webp.settings
    png = client.render("cube", width=40, height=24, renderer="cpu")
    # WebP is lossless: the same pixels as the PNG.
    assert np.array_equal(webp.to_numpy(), png.to_numpy())


def test_spectral_settings(client: spectravol.Client) -> None:
    img = client.render(
        "cube", width=24, height=24, renderer="cpu", mode="spectral", bands=6, step=1.0, km_sampling="point"
    )
    s = img.settings
    assert (s["mode"], s["bands"], s["step"], s["km_sampling"], s["km_composition"]) == (
        "spectral",
        6,
        1.0,
        "point",
        "exact",
    )
    assert img.to_numpy().shape == (24, 24, 3)


def test_look_at_and_dict_cameras(client: spectravol.Client) -> None:
    orbit = client.render("cube", width=16, height=16, renderer="cpu", camera=spectravol.Orbit(30, 20, 2.5))
    as_dict = client.render(
        "cube",
        width=16,
        height=16,
        renderer="cpu",
        camera={"azimuth_deg": 30, "elevation_deg": 20, "distance": 2.5},
    )
    assert as_dict.etag == orbit.etag
    look = client.render(
        "cube", width=16, height=16, renderer="cpu", camera=spectravol.LookAt(eye=(0, 0, 400), target=(0, 0, 0))
    )
    assert look.to_numpy().shape == (16, 16, 3)


def test_render_json(client: spectravol.Client) -> None:
    body = spectravol.render_body("cube", width=16, height=8, renderer="cpu", background=(0.1, 0.2, 0.3), shading=True)
    assert body == {
        "dataset": "cube",
        "width": 16,
        "height": 8,
        "renderer": "cpu",
        "background": [0.1, 0.2, 0.3],
        "shading": True,
    }
    assert client.render_json(body).to_numpy().shape == (8, 16, 3)


def test_reading_endpoints(client: spectravol.Client) -> None:
    h = client.health()
    assert h["status"] == "ok" and "adapter" in h and "frame_cache" in h
    ids = {d["id"]: d for d in client.datasets()}
    assert {"cube", "refractive-cube", "head", "convection"} <= set(ids)
    assert ids["head"]["builtin"] is True and ids["head"]["dims"] == [256, 256, 225]
    head = client.dataset("head")
    assert len(head["histogram"]) == 256 and "default_camera" in head
    names = [m["name"] for m in client.materials()]
    assert "air" in names and "bone" in names
    doc = client.openapi()
    assert doc["openapi"].startswith("3.") and "/api/v1/render" in doc["paths"]


def test_an_undecodable_image_raises_on_decoding() -> None:
    img = spectravol.RenderedImage.from_response(b"nope", {"content-type": "image/png", "x-settings": "{bad"})
    assert img.settings == {} and img.render_time_ms is None
    with pytest.raises(Exception):
        img.to_numpy()


def test_surface_styles_and_lighting(client: spectravol.Client) -> None:
    iso = [{"value": 0.5, "rgb": [0.9, 0.3, 0.2]}]
    body = spectravol.render_body("cube", width=24, height=24, style="isosurface", isosurfaces=iso,
                                  lighting={"specular": 0.5, "shadows": True})
    assert body["style"] == "isosurface" and body["isosurfaces"] == iso
    assert body["lighting"] == {"specular": 0.5, "shadows": True}
    surface = client.render("cube", width=24, height=24, renderer="cpu", style="isosurface", isosurfaces=iso,
                            lighting={"shadows": True, "light": {"direction": [1, 1, 1]}})
    assert surface.settings["style"] == "isosurface" and surface.settings["isosurfaces"] == 1
    volume = client.render("cube", width=24, height=24, renderer="cpu")
    assert not np.array_equal(surface.to_numpy(), volume.to_numpy())
    with pytest.raises(spectravol.SpectravolError) as err:
        client.render("cube", width=24, height=24, style="volume", lighting={"shadows": True})
    assert err.value.status == 422 and err.value.field == "lighting.shadows"
