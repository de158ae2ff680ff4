"""Helpers of the tests (importable as `support`: pytest puts this directory on sys.path)."""

from __future__ import annotations

import numpy as np

import spectravol

# -------------------------------------------------------------------------------------------------------------
# An asymmetric volume whose renders show whether x, y and z arrived as they were meant


#: (nz, ny, nx): every axis has its own length, so a swap shows in the dims too.
MARKER_SHAPE = (8, 16, 24)


def marker_volume(lo: float, hi: float, dtype: "np.typing.DTypeLike") -> np.ndarray:
    """``[z, y, x]``: ``lo`` everywhere but a block at high x, low y, low z, which is ``hi``. A flip of any axis
    moves the block; a swap of x and z or of x and y moves it too (and a swap of y and z changes the dims)."""
    a = np.full(MARKER_SHAPE, lo, dtype=dtype)
    nz, ny, nx = MARKER_SHAPE
    a[: nz // 2, : ny // 2, nx // 2 :] = hi
    return a


def quadrants(img: np.ndarray) -> np.ndarray:
    """Mean brightness of the image's quadrants: [[top-left, top-right], [bottom-left, bottom-right]]."""
    g = img.astype(np.float64).mean(axis=2)
    h, w = g.shape
    return np.array(
        [
            [g[: h // 2, : w // 2].mean(), g[: h // 2, w // 2 :].mean()],
            [g[h // 2 :, : w // 2].mean(), g[h // 2 :, w // 2 :].mean()],
        ]
    )


def assert_marker_renders(client: spectravol.Client, dataset: spectravol.DatasetInfo, lo: float, hi: float) -> None:
    """Looking down -z (azimuth 0: +x to the right, +y up) the block is bottom-right; looking down -x (azimuth
    90: +z to the left) it is bottom-right too. A flipped or swapped axis puts it elsewhere, voxels in the wrong
    memory order smear it over the image."""
    # Spectral with four bands: on the debug build's CPU renderer this is several times cheaper to set up than an
    # RGBA transfer function's pre-integration table. Clear air below, white ColorChecker paint in the block.
    materials = {"points": [{"value": lo, "material": "air"}, {"value": hi, "material": "cc-white"}]}
    for azimuth, where in ((0, (1, 1)), (90, (1, 1))):
        img = client.render(
            dataset,
            width=32,
            height=32,
            camera=spectravol.Orbit(azimuth_deg=azimuth, elevation_deg=0, distance=2.5),
            mode="spectral",
            bands=4,
            materials=materials,
            background="black",
            renderer="cpu",
        )
        q = quadrants(img.to_numpy())
        others = [q[i, j] for i in range(2) for j in range(2) if (i, j) != where]
        assert q[where] > 20 and max(others) < q[where] / 3, (
            f"azimuth {azimuth}: the marker should fill quadrant {where} only; quadrant means {q.round(1).tolist()}"
        )
