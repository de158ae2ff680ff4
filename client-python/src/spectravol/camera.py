"""Cameras of a render request (the server's ``camera`` object).

World units are mm, with the volume centred at the origin and its extents ``dims x spacing``; y is up. An orbit
starts on +z (azimuth 0, looking towards -z with +x to the right of the image) and turns towards +x (azimuth 90);
elevation raises the eye towards +y. Its ``distance`` is in multiples of the volume's largest side.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple, Union

__all__ = ["Camera", "LookAt", "Orbit", "camera_json"]

Vec3 = Tuple[float, float, float]


def _vec3(name: str, v: Sequence[float]) -> Vec3:
    t = tuple(float(x) for x in v)
    if len(t) != 3:
        raise ValueError(f"`{name}` needs 3 values, got {len(t)}")
    return (t[0], t[1], t[2])


@dataclass(frozen=True)
class Orbit:
    """An eye orbiting ``target`` (the volume's centre when ``None``). Defaults are the web client's view."""

    azimuth_deg: float = 30.0
    elevation_deg: float = 20.0
    distance: float = 2.5
    target: Optional[Sequence[float]] = None
    fov_deg: Optional[float] = None
    orthographic: bool = False

    def to_json(self) -> Dict[str, Any]:
        out: Dict[str, Any] = {
            "azimuth_deg": float(self.azimuth_deg),
            "elevation_deg": float(self.elevation_deg),
            "distance": float(self.distance),
        }
        if self.target is not None:
            out["target"] = list(_vec3("target", self.target))
        if self.fov_deg is not None:
            out["fov_deg"] = float(self.fov_deg)
        if self.orthographic:
            out["orthographic"] = True
        return out

    def rotated(self, d_azimuth: float = 0.0, d_elevation: float = 0.0) -> "Orbit":
        """This orbit turned by the given degrees: azimuth wrapped to [0, 360), elevation kept within +-89 (the
        server refuses the poles), as the web client does."""
        az = (self.azimuth_deg + d_azimuth) % 360.0
        el = max(-89.0, min(89.0, self.elevation_deg + d_elevation))
        return replace(self, azimuth_deg=az, elevation_deg=el)

    def zoomed(self, factor: float) -> "Orbit":
        """The distance times ``factor``, kept within [0.2, 50] as in the web client."""
        return replace(self, distance=max(0.2, min(50.0, self.distance * factor)))


@dataclass(frozen=True)
class LookAt:
    """An explicit eye, target and up vector, in mm."""

    eye: Sequence[float]
    target: Sequence[float]
    up: Sequence[float] = (0.0, 1.0, 0.0)
    fov_deg: Optional[float] = None
    orthographic: bool = False

    def to_json(self) -> Dict[str, Any]:
        out: Dict[str, Any] = {
            "eye": list(_vec3("eye", self.eye)),
            "target": list(_vec3("target", self.target)),
            "up": list(_vec3("up", self.up)),
        }
        if self.fov_deg is not None:
            out["fov_deg"] = float(self.fov_deg)
        if self.orthographic:
            out["orthographic"] = True
        return out


Camera = Union[Orbit, LookAt, Mapping[str, Any]]


def camera_json(camera: Optional[Camera]) -> Optional[Dict[str, Any]]:
    """The JSON object of a camera; a mapping is passed on as it is (the server checks it)."""
    if camera is None:
        return None
    if isinstance(camera, (Orbit, LookAt)):
        return camera.to_json()
    if isinstance(camera, Mapping):
        return dict(camera)
    raise TypeError(f"camera must be an Orbit, a LookAt or a mapping, got {type(camera).__name__}")
