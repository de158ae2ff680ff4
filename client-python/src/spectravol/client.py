"""The blocking client of the spectravol HTTP API (``/api/v1/openapi.json`` describes the API)."""

from __future__ import annotations

import os
import time
from typing import (
    Any,
    Callable,
    Dict,
    Iterable,
    List,
    Mapping,
    Optional,
    Sequence,
    Union,
)

import httpx

from ._errors import SpectravolError
from ._http import RetryPolicy, error_from_response, transport_error
from .arrays import prepare_raw, spacing_xyz
from .camera import Camera, camera_json
from .files import FORMATS, detect_format, file_body
from .image import RenderedImage
from .types import DatasetInfo, DatasetSummary, Health

__all__ = ["Client", "DatasetRef", "render_body"]

DatasetRef = Union[str, Mapping[str, Any]]
"""A dataset id (``"head"``, ``"ds-3"``), or a dataset as returned by :meth:`Client.upload` / :meth:`Client.datasets`."""

_UNSET: Any = object()


def _dataset_id(dataset: DatasetRef) -> str:
    if isinstance(dataset, str):
        return dataset
    if isinstance(dataset, Mapping) and isinstance(dataset.get("id"), str):
        return str(dataset["id"])
    raise TypeError(f"dataset must be an id or a dataset mapping with an `id`, got {type(dataset).__name__}")


def _csv(values: Iterable[Any]) -> str:
    return ",".join(repr(float(v)) if isinstance(v, float) else str(v) for v in values)


def render_body(
    dataset: DatasetRef,
    *,
    width: int = 512,
    height: int = 512,
    camera: Optional[Camera] = None,
    mode: Optional[str] = None,
    step: Optional[float] = None,
    bands: Optional[int] = None,
    renderer: Optional[str] = None,
    format: Optional[str] = None,
    quality: Optional[int] = None,
    transfer_function: Optional[Mapping[str, Any]] = None,
    materials: Optional[Mapping[str, Any]] = None,
    background: Optional[Union[str, Sequence[float]]] = None,
    style: Optional[str] = None,
    isosurfaces: Optional[Sequence[Mapping[str, Any]]] = None,
    lighting: Optional[Mapping[str, Any]] = None,
    **options: Any,
) -> Dict[str, Any]:
    """The JSON body of ``POST /api/v1/render``. Options left ``None`` are left out, so the server's defaults (and
    the dataset's default camera, transfer function, materials and background) apply. ``options`` are further
    fields of the request, passed as they are (``shading``, ``gradient``, ``precomputed_gradients``,
    ``max_reflections``, ``dispersion_tolerance``, ``km_sampling``, ``km_composition``, ``filtering``); the server
    refuses unknown ones with a 422 naming them."""
    body: Dict[str, Any] = {"dataset": _dataset_id(dataset), "width": width, "height": height}
    cam = camera_json(camera)
    if cam is not None:
        body["camera"] = cam
    for key, value in (
        ("mode", mode),
        ("step", step),
        ("bands", bands),
        ("renderer", renderer),
        ("format", format),
        ("quality", quality),
        ("transfer_function", transfer_function),
        ("materials", materials),
        ("style", style),
        ("lighting", None if lighting is None else dict(lighting)),
    ):
        if value is not None:
            body[key] = value
    if isosurfaces is not None:
        body["isosurfaces"] = [dict(surface) for surface in isosurfaces]
    if background is not None:
        body["background"] = background if isinstance(background, str) else [float(c) for c in background]
    for key, value in options.items():
        if value is not None:
            body[key] = value
    return body


class Client:
    """A spectravol server at ``url`` (e.g. ``http://127.0.0.1:8080``).

    ``token``: sent as ``Authorization: Bearer <token>`` on every request: what a server started with ``--token``
    (or ``SPECTRAVOL_TOKEN``, ``--token-file``) asks of uploads and deletions, and of renders with
    ``--token-for-renders`` (401 ``token_required`` or ``invalid_token`` otherwise); a server without tokens
    ignores it.

    ``timeout``: seconds for connecting and for each read or write of a request (httpx's meaning); uploads use
    ``upload_timeout``, since the server may take a while to decode a large volume.

    503 answers (the render queue is full, too many requests or uploads at once, the GPU out of memory) are
    retried after the server's ``Retry-After``, at most ``max_retries`` times and ``max_retry_wait`` seconds of
    waiting in all (``max_retries=0``: never); ``on_retry(error, wait_seconds)`` is called before each wait.
    ``retry`` (a :class:`~spectravol.RetryPolicy`) replaces both bounds and sets the wait used when a 503 has no
    Retry-After. Every other error, and a 503 beyond those bounds, raises :class:`SpectravolError`.

    Use it as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        url: str = "http://127.0.0.1:8080",
        token: Optional[str] = None,
        timeout: float = 60.0,
        *,
        upload_timeout: float = 600.0,
        max_retries: int = 3,
        max_retry_wait: float = 30.0,
        on_retry: Optional[Callable[[SpectravolError, float], None]] = None,
        retry: Optional[RetryPolicy] = None,
        headers: Optional[Mapping[str, str]] = None,
        transport: Optional[httpx.BaseTransport] = None,
    ) -> None:
        self.url = url.rstrip("/")
        self.token = token
        self.timeout = timeout
        self.upload_timeout = upload_timeout
        self.retry = retry if retry is not None else RetryPolicy(max_retries=max_retries, max_wait=max_retry_wait)
        self.on_retry = on_retry
        hdrs = {"user-agent": "spectravol-python"}
        hdrs.update(headers or {})
        if token is not None:
            hdrs["authorization"] = f"Bearer {token}"
        self._headers = hdrs
        self._sleep: Callable[[float], None] = time.sleep
        self._http = httpx.Client(base_url=self.url, headers=hdrs, timeout=timeout, transport=transport)

    # -- plumbing ------------------------------------------------------------------------------------------------

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Client({self.url!r})"

    def request(
        self,
        method: str,
        path: str,
        *,
        params: Optional[Mapping[str, Any]] = None,
        json: Any = _UNSET,
        content: Union[bytes, Callable[[], Iterable[bytes]], None] = None,
        headers: Optional[Mapping[str, str]] = None,
        timeout: Optional[float] = None,
    ) -> httpx.Response:
        """One API request with the retry of 503s; returns the 2xx (or 304) response, raises
        :class:`SpectravolError` for anything else. ``content`` is bytes, or a function returning a fresh iterable
        of chunks for each try (with ``Content-Length`` in ``headers``). The typed methods are built on this; it is
        public for what they do not cover."""
        waited = 0.0
        retries = 0
        while True:
            kwargs: Dict[str, Any] = {"params": params, "headers": headers}
            if json is not _UNSET:
                kwargs["json"] = json
            if content is not None:
                kwargs["content"] = content() if callable(content) else content
            if timeout is not None:
                kwargs["timeout"] = timeout
            try:
                resp = self._http.request(method, path, **kwargs)
            except httpx.HTTPError as e:
                raise transport_error(e, f"{method} {self.url}{path}") from e
            if resp.status_code < 400:
                return resp
            err = error_from_response(resp, attempts=retries + 1)
            wait = self.retry.delay(err, retries, waited)
            if wait is None:
                raise err
            if self.on_retry is not None:
                self.on_retry(err, wait)
            self._sleep(wait)
            waited += wait
            retries += 1

    def _json(self, method: str, path: str, **kwargs: Any) -> Any:
        resp = self.request(method, path, **kwargs)
        try:
            return resp.json()
        except ValueError as e:
            raise SpectravolError(
                resp.status_code, "unexpected_response", f"{method} {path}: the answer is not JSON"
            ) from e

    # -- reading -------------------------------------------------------------------------------------------------

    def health(self) -> Health:
        """``GET /health``: renderer (``adapter``, ``adapter_kind``, ``cpu_fallback``), store, frame cache, queue."""
        result: Health = self._json("GET", "/health")
        return result

    def openapi(self) -> Dict[str, Any]:
        """The server's OpenAPI document."""
        result: Dict[str, Any] = self._json("GET", "/api/v1/openapi.json")
        return result

    def datasets(self) -> List[DatasetSummary]:
        """All datasets (built-ins, ``--data-dir`` files and uploads), without histograms."""
        result: List[DatasetSummary] = self._json("GET", "/api/v1/datasets")["datasets"]
        return result

    def dataset(self, dataset: DatasetRef) -> DatasetInfo:
        """One dataset's full metadata: dims, spacing, dtype, value and data ranges, histogram, defaults."""
        result: DatasetInfo = self._json("GET", f"/api/v1/datasets/{_dataset_id(dataset)}")
        return result

    def materials(self) -> List[Dict[str, Any]]:
        """The material library (names usable in ``materials`` points), with the library's details."""
        result: List[Dict[str, Any]] = self._json("GET", "/api/v1/materials")["materials"]
        return result

    # -- writing -------------------------------------------------------------------------------------------------

    def upload(
        self,
        array: Any,
        spacing: Union[float, Sequence[float]],
        name: Optional[str] = None,
        units: Optional[str] = None,
        *,
        axes: str = "zyx",
        dtype: Optional[str] = None,
    ) -> DatasetInfo:
        """Uploads a 3-D numpy array as raw voxels and returns the new dataset (its ``id`` is for :meth:`render`).

        ``axes`` names the array's axes: the default ``"zyx"`` means ``array[z, y, x]`` (shape ``(nz, ny, nx)``),
        the natural layout of a C-order array whose x runs fastest; an array indexed ``[x, y, z]``, as nibabel's
        ``get_fdata()``, is ``axes="xyz"``. The layout in memory (C, Fortran, strided, reversed) does not matter.
        ``spacing`` is in mm, one number or three **in x, y, z order** whatever ``axes`` is.

        dtypes: u8, u16, i16 and f32 go as they are (either byte order); bool, int8, float16, float64 and wider
        integers are converted without changing values where possible (see :mod:`spectravol.arrays`); ``dtype``
        forces one of ``"u8"``, ``"u16"``, ``"i16"``, ``"f32"``. Complex, object and string arrays raise
        ``TypeError``; NaN or infinite floats are refused by the server (422 ``not_finite``).
        """
        raw = prepare_raw(array, axes=axes, dtype=dtype)
        sx, sy, sz = spacing_xyz(spacing)
        params: Dict[str, str] = {
            "name": name if name is not None else "array",
            "dims": _csv(raw.dims),
            "dtype": raw.dtype,
            "spacing": _csv((sx, sy, sz)),
        }
        if raw.data.dtype.itemsize > 1:
            params["endian"] = raw.endian
        if units is not None:
            params["units"] = units
        result: DatasetInfo = self._json(
            "POST",
            "/api/v1/datasets",
            params=params,
            content=raw.chunks,
            headers={"content-type": "application/octet-stream", "content-length": str(raw.nbytes)},
            timeout=self.upload_timeout,
        )
        return result

    def upload_file(
        self,
        path: Union[str, "os.PathLike[str]"],
        name: Optional[str] = None,
        units: Optional[str] = None,
        *,
        format: Optional[str] = None,
    ) -> DatasetInfo:
        """Uploads an NRRD (``.nrrd``, attached header), NIfTI-1 (``.nii``, ``.nii.gz``) or DICOM file (a slice or
        multi-frame ``.dcm``, a ``.tar`` of a series, or a directory of a series' slice files, sent as a tar).

        The format comes from the name (``format`` overrides: ``"nrrd"``, ``"nifti"``, ``"dicom"``); dims, dtype,
        spacing and orientation come from the file. ``name`` defaults to the file's name.
        """
        fmt = format if format is not None else detect_format(path)
        if fmt not in FORMATS:
            raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
        body = file_body(path, fmt)
        try:
            default_name = os.path.basename(os.fspath(path).rstrip("/\\")) or "file"
            params = {"name": name if name is not None else default_name, "format": fmt}
            if units is not None:
                params["units"] = units
            result: DatasetInfo = self._json(
                "POST",
                "/api/v1/datasets",
                params=params,
                content=body.chunks,
                headers={"content-type": "application/octet-stream", "content-length": str(body.size)},
                timeout=self.upload_timeout,
            )
            return result
        finally:
            body.close()

    def delete(self, dataset: DatasetRef) -> None:
        """Deletes an uploaded dataset (built-ins are 403 ``builtin_dataset``, unknown ids 404)."""
        self.request("DELETE", f"/api/v1/datasets/{_dataset_id(dataset)}")

    # -- rendering -----------------------------------------------------------------------------------------------

    def render(
        self,
        dataset: DatasetRef,
        *,
        width: int = 512,
        height: int = 512,
        camera: Optional[Camera] = None,
        mode: Optional[str] = None,
        step: Optional[float] = None,
        bands: Optional[int] = None,
        renderer: Optional[str] = None,
        format: Optional[str] = None,
        quality: Optional[int] = None,
        transfer_function: Optional[Mapping[str, Any]] = None,
        materials: Optional[Mapping[str, Any]] = None,
        background: Optional[Union[str, Sequence[float]]] = None,
        style: Optional[str] = None,
        isosurfaces: Optional[Sequence[Mapping[str, Any]]] = None,
        lighting: Optional[Mapping[str, Any]] = None,
        **options: Any,
    ) -> RenderedImage:
        """Renders one frame (``POST /api/v1/render``).

        ``camera``: an :class:`~spectravol.Orbit`, a :class:`~spectravol.LookAt` or the JSON object; the dataset's
        default view when ``None``. ``mode``: ``"rgba"`` (default), ``"spectral"`` or ``"spectral_refractive"``.
        ``step``: in smallest voxel spacings (default 0.5). ``bands``: spectral bands, 1..64 (default 31).
        ``renderer``: ``"auto"``, ``"gpu"`` or ``"cpu"``. ``format``: ``"png"`` (default), ``"jpeg"`` (with
        ``quality`` 1..100) or ``"webp"``. ``transfer_function`` (``{"points": [{"value", "rgb", "alpha"}]}``) and
        ``materials`` (``{"points": [{"value", "material"}]}``) are in the dataset's data units. ``style``:
        ``"volume"`` (default), ``"isosurface"`` or ``"mixed"`` (the volume up to the first surface, then the
        surface); ``isosurfaces``: up to 4 ``{"value", "rgb", "alpha", "material"}`` (the dataset's
        ``default_isosurfaces`` when ``None``); ``lighting``: ``{"ambient", "diffuse", "specular", "shininess",
        "shadows", "light": {"direction", "space", "rgb", "spectrum"}}`` (VTK's defaults under a white headlight
        when ``None``). Further request fields go in ``options``; see :func:`render_body`.
        """
        body = render_body(
            dataset,
            width=width,
            height=height,
            camera=camera,
            mode=mode,
            step=step,
            bands=bands,
            renderer=renderer,
            format=format,
            quality=quality,
            transfer_function=transfer_function,
            materials=materials,
            background=background,
            style=style,
            isosurfaces=isosurfaces,
            lighting=lighting,
            **options,
        )
        return self.render_json(body)

    def render_json(self, body: Mapping[str, Any]) -> RenderedImage:
        """Renders a request given as its JSON body (e.g. a scene file of ``spectravol render``)."""
        resp = self.request("POST", "/api/v1/render", json=dict(body))
        if not resp.headers.get("content-type", "").startswith("image/"):
            raise SpectravolError(resp.status_code, "unexpected_response", "the render answer is not an image")
        return RenderedImage.from_response(resp.content, resp.headers)
