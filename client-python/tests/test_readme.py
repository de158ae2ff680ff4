"""The README's NIfTI example runs as written, on a small NIfTI and a few small frames."""

from __future__ import annotations

import re
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
from PIL import Image

README = Path(__file__).resolve().parents[1] / "README.md"


def example() -> str:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)
    found = [b for b in blocks if "nibabel" in b and ".gif" in b]
    assert len(found) == 1, "the README has one NIfTI-to-GIF example"
    return found[0]


def set_constant(code: str, name: str, value: str) -> str:
    pattern = re.compile(rf"^{name} = .*$", flags=re.M)
    assert pattern.search(code), f"the example sets {name}"
    return pattern.sub(f"{name} = {value}", code, count=1)


def test_the_nifti_example(server, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    # A small head-like phantom: a shell of "bone" around "tissue", in a NIfTI with 1.5 mm voxels.
    n = 24
    x, y, z = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    r = np.sqrt(x**2 + y**2 + (z * 0.8) ** 2)
    vol = np.where(r < 0.9, 300, 0) + np.where(r < 0.75, -150, 0)
    path = tmp_path / "phantom.nii.gz"
    nib.save(nib.Nifti1Image(vol.astype(np.int16), np.diag([1.5, 1.5, 1.5, 1.0])), path)

    code = example()
    code = set_constant(code, "URL", repr(server.url))
    code = set_constant(code, "PATH", repr(str(path)))
    code = set_constant(code, "SIZE", "32")
    code = set_constant(code, "AZIMUTHS", "range(0, 360, 120)")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, str(README), "exec"), {"__name__": "readme_example"})

    gif = Image.open(tmp_path / "ch2.gif")
    assert gif.n_frames == 3 and gif.size == (32, 32)
    frames = []
    for i in range(gif.n_frames):
        gif.seek(i)
        frames.append(np.asarray(gif.convert("RGB"), dtype=np.float64))
    assert all(f.mean() > 5 for f in frames), "the phantom is visible in every frame"
