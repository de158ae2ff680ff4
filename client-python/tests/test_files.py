"""upload_file: NIfTI (written with nibabel), NRRD (written by hand), DICOM (written with pydicom) and the format
detection."""

from __future__ import annotations

import gzip
from pathlib import Path
from typing import Iterator, List

import nibabel as nib
import numpy as np
import pytest
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

import spectravol
from spectravol.files import detect_format
from support import MARKER_SHAPE, assert_marker_renders, marker_volume

NZ, NY, NX = MARKER_SHAPE


@pytest.fixture
def uploaded(client: spectravol.Client) -> Iterator[List[str]]:
    ids: List[str] = []
    yield ids
    for i in ids:
        client.delete(i)


def test_nifti_keeps_axes_and_spacing(client: spectravol.Client, uploaded: List[str], tmp_path: Path) -> None:
    a = marker_volume(10, 200, np.uint8)  # [z, y, x]
    path = tmp_path / "marker.nii.gz"
    # nibabel's arrays are [x, y, z]; an identity affine is RAS as stored.
    nib.save(nib.Nifti1Image(np.ascontiguousarray(a.T), np.eye(4)), path)
    ds = client.upload_file(path)
    uploaded.append(ds["id"])
    assert ds["name"] == "marker.nii.gz"
    assert ds["dims"] == [NX, NY, NZ] and ds["dtype"] == "u8" and ds["orientation"] == "RAS"
    assert ds["data_range"] == [10, 200]
    assert_marker_renders(client, ds, 10, 200)

    aniso = tmp_path / "aniso.nii"
    nib.save(nib.Nifti1Image(a.T.astype(np.int16) - 500, np.diag([0.5, 1.25, 2.0, 1.0])), aniso)
    ds = client.upload_file(aniso, name="aniso", units="HU")
    uploaded.append(ds["id"])
    assert ds["spacing"] == pytest.approx([0.5, 1.25, 2.0])
    assert (ds["name"], ds["units"], ds["dtype"]) == ("aniso", "HU", "i16")
    assert ds["data_range"] == [-490, -300]


def test_the_format_can_be_given(client: spectravol.Client, uploaded: List[str], tmp_path: Path) -> None:
    path = tmp_path / "volume.bin"
    nib.save(nib.Nifti1Image(np.ones((3, 4, 5), np.float32), np.eye(4)), tmp_path / "v.nii")
    path.write_bytes((tmp_path / "v.nii").read_bytes())
    with pytest.raises(ValueError):
        detect_format(path)
    ds = client.upload_file(path, format="nifti")
    uploaded.append(ds["id"])
    assert ds["dims"] == [3, 4, 5] and ds["dtype"] == "f32"


def nrrd_bytes(a: np.ndarray, encoding: str) -> bytes:
    """An attached-header NRRD of a [z, y, x] array (NRRD's sizes are fastest first: x y z)."""
    nz, ny, nx = a.shape
    data = np.ascontiguousarray(a).astype("<u2").tobytes()
    if encoding == "gzip":
        data = gzip.compress(data)
    header = (
        "NRRD0004\n"
        "type: uint16\n"
        "dimension: 3\n"
        f"sizes: {nx} {ny} {nz}\n"
        "spacings: 0.5 0.5 1.5\n"
        "endian: little\n"
        f"encoding: {encoding}\n\n"
    )
    return header.encode() + data


@pytest.mark.parametrize("encoding", ["raw", "gzip"])
def test_nrrd(client: spectravol.Client, uploaded: List[str], tmp_path: Path, encoding: str) -> None:
    a = marker_volume(100, 40000, np.uint16)
    path = tmp_path / f"marker-{encoding}.nrrd"
    path.write_bytes(nrrd_bytes(a, encoding))
    ds = client.upload_file(path)
    uploaded.append(ds["id"])
    assert ds["dims"] == [NX, NY, NZ] and ds["dtype"] == "u16"
    assert ds["spacing"] == pytest.approx([0.5, 0.5, 1.5])
    assert ds["data_range"] == [100, 40000] and ds["orientation"] == "file order"


def write_ct_series(directory: Path, a: np.ndarray, spacing_z: float = 2.0) -> List[Path]:
    """One CT slice per z of a [z, y, x] uint16 array, HU = stored - 1024, axial (rows along +y, columns +x)."""
    directory.mkdir(parents=True, exist_ok=True)
    series, study = generate_uid(), generate_uid()
    paths = []
    for k, plane in enumerate(a):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = CTImageStorage
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.Modality = "CT"
        ds.StudyInstanceUID = study
        ds.SeriesInstanceUID = series
        ds.InstanceNumber = k + 1
        ds.Rows, ds.Columns = plane.shape
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.BitsAllocated = 16
        ds.BitsStored = 16
        ds.HighBit = 15
        ds.PixelRepresentation = 0
        ds.PixelSpacing = [0.75, 0.75]
        ds.SliceThickness = spacing_z
        ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
        ds.ImagePositionPatient = [0, 0, k * spacing_z]
        ds.RescaleSlope = 1
        ds.RescaleIntercept = -1024
        ds.RescaleType = "HU"
        ds.PixelData = np.ascontiguousarray(plane, dtype="<u2").tobytes()
        path = directory / f"slice{k:03d}.dcm"
        ds.save_as(path, enforce_file_format=True)
        paths.append(path)
    return paths


def test_dicom_series_as_a_directory(client: spectravol.Client, uploaded: List[str], tmp_path: Path) -> None:
    a = marker_volume(1024, 2024, np.uint16)
    paths = write_ct_series(tmp_path / "series", a)
    # Slices in a shuffled order on disk, and a file that is not DICOM: the server sorts by position, the client
    # sends only the DICOM files.
    (tmp_path / "series" / "README.txt").write_text("not a slice")
    paths[0].rename(tmp_path / "series" / "zz-first.dcm")
    ds = client.upload_file(tmp_path / "series")
    uploaded.append(ds["id"])
    assert ds["name"] == "series"
    assert ds["dims"] == [NX, NY, NZ]
    assert ds["spacing"] == pytest.approx([0.75, 0.75, 2.0])
    assert ds["units"] == "HU"
    assert ds["data_range"] == [0, 1000]
    assert ds["orientation"] == "RAS"


def test_one_dicom_file(client: spectravol.Client, uploaded: List[str], tmp_path: Path) -> None:
    a = marker_volume(1024, 2024, np.uint16)
    path = write_ct_series(tmp_path / "one", a[:1])[0]
    ds = client.upload_file(path, name="one slice")
    uploaded.append(ds["id"])
    assert ds["dims"] == [NX, NY, 1] and ds["units"] == "HU"
    # Without an extension: told by the DICM magic.
    bare = tmp_path / "IMG0001"
    bare.write_bytes(path.read_bytes())
    assert detect_format(bare) == "dicom"


@pytest.mark.parametrize(
    "name,fmt",
    [
        ("a.nrrd", "nrrd"),
        ("A.NRRD", "nrrd"),
        ("a.nii", "nifti"),
        ("brain.nii.gz", "nifti"),
        ("x.dcm", "dicom"),
        ("x.IMA", "dicom"),
        ("series.tar", "dicom"),
    ],
)
def test_detect_format(name: str, fmt: str) -> None:
    assert detect_format(name) == fmt


@pytest.mark.parametrize("name", ["a.nhdr", "a.hdr", "a.img", "a.raw", "a.nii.bz2"])
def test_detect_format_refuses(name: str) -> None:
    with pytest.raises(ValueError):
        detect_format(name)
