"""Volume files as uploads: the format from the file name, and the body (a DICOM directory becomes a tar)."""

from __future__ import annotations

import os
import tarfile
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Callable, Iterator, List, Optional, Union

__all__ = ["FORMATS", "FileBody", "detect_format", "file_body"]

#: The file formats the server reads from an upload body.
FORMATS = ("nrrd", "nifti", "dicom")

CHUNK_BYTES = 1 << 20

PathLike = Union[str, "os.PathLike[str]"]


def _has_dicm_magic(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            f.seek(128)
            return f.read(4) == b"DICM"
    except OSError:
        return False


def detect_format(path: PathLike) -> str:
    """``nrrd``, ``nifti`` or ``dicom`` from a path: ``.nrrd``; ``.nii``, ``.nii.gz``; ``.dcm``, ``.dicom``,
    ``.ima``, a ``.tar`` of slices, a directory of slices, or any file with DICOM's ``DICM`` magic. Raises
    ``ValueError`` for what the server cannot take as an upload (a detached ``.nhdr`` header, Analyze
    ``.hdr``/``.img`` pairs) or cannot be told."""
    p = Path(path)
    name = p.name.lower()
    if p.is_dir():
        return "dicom"
    if name.endswith(".nrrd"):
        return "nrrd"
    if name.endswith(".nhdr"):
        raise ValueError(
            f"{p}: a detached NRRD header (.nhdr) names a separate data file, and uploads take one file; "
            "convert it to an attached .nrrd, or load it with --data-dir on the server"
        )
    if name.endswith(".nii") or name.endswith(".nii.gz"):
        return "nifti"
    if name.endswith(".hdr") or name.endswith(".img"):
        raise ValueError(f"{p}: Analyze/NIfTI pairs (.hdr + .img) are not read by the server; convert to .nii")
    if name.endswith((".dcm", ".dicom", ".ima", ".tar")):
        return "dicom"
    if p.is_file() and _has_dicm_magic(p):
        return "dicom"
    raise ValueError(f"{p}: cannot tell the format from the name; pass format= one of {', '.join(FORMATS)}")


def _dicom_files(directory: Path) -> List[Path]:
    """The DICOM files directly in ``directory`` (``.dcm`` or the DICM magic), sorted by name."""
    out = []
    for entry in sorted(directory.iterdir()):
        if not entry.is_file() or entry.name.startswith("."):
            continue
        if entry.name.lower().endswith(".dcm") or _has_dicm_magic(entry):
            out.append(entry)
    return out


@dataclass
class FileBody:
    """An upload body that can be sent more than once (503 retries): a file on disk, or a temporary file."""

    size: int
    _open: Callable[[], IO[bytes]]
    _close: Optional[Callable[[], None]] = None

    def chunks(self) -> Iterator[bytes]:
        f = self._open()
        try:
            f.seek(0)
            while True:
                b = f.read(CHUNK_BYTES)
                if not b:
                    break
                yield b
        finally:
            if self._close is None:
                f.close()

    def close(self) -> None:
        if self._close is not None:
            self._close()


def file_body(path: PathLike, fmt: str) -> FileBody:
    """The body for ``path`` in ``fmt``: the file itself, or for a DICOM directory an uncompressed tar of its slice
    files (written to a temporary file, not to memory)."""
    p = Path(path)
    if p.is_dir():
        if fmt != "dicom":
            raise ValueError(f"{p} is a directory: only DICOM series are uploaded as directories")
        files = _dicom_files(p)
        if not files:
            raise ValueError(f"{p}: no DICOM files in this directory (.dcm, or files with the DICM magic)")
        tmp = tempfile.TemporaryFile()
        try:
            with tarfile.open(fileobj=tmp, mode="w", format=tarfile.USTAR_FORMAT) as tar:
                for i, f in enumerate(files):
                    # Plain member names: the server takes every member; sub-paths from here are not wanted.
                    tar.add(str(f), arcname=f"{i:05d}_{f.name}"[:99], recursive=False)
            size = tmp.tell()
        except BaseException:
            tmp.close()
            raise
        return FileBody(size=size, _open=lambda: tmp, _close=tmp.close)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such file")
    return FileBody(size=p.stat().st_size, _open=lambda: open(p, "rb"))
