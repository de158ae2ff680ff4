#!/usr/bin/env python3
"""Peer benchmark: one volume rendered by VTK's CPU ray caster (vtkFixedPointVolumeRayCastMapper), timed.

Run with the venv that scripts/peer-setup creates (it prints the python path):

    target/peer-venv/bin/python bench/peer/vtk_render.py --raw head.raw --dims 256,256,225 --dtype u8 \\
        --spacing 1,1,1 --tf '[{"value":0,"rgb":[0,0,0],"alpha":0},{"value":255,"rgb":[1,1,1],"alpha":0.2}]' \\
        --step 0.5 --width 512 --height 512 --azimuth 30 --elevation 20 --distance 640 --fov 30 \\
        --shade on --ambient 0.1 --diffuse 0.7 --specular 0.2 --specular-power 10 --frames 5 --out vtk.png

prints one JSON object on stdout: {"vtk_version", "median_ms", "frames_ms", "threads", "mapper",
"sample_distance_mm", "notes", ...}; VTK's own messages go to stderr. With --serve it prints that object without
the frames after the warm-up and then renders on commands, one per stdin line, one JSON line each: `frame` (one
timed frame: {"ms"}), `save` (the PNG of --out: {"saved"}), `quit`; the peer bench alternates these frames with
its own. `--tf` takes the JSON text or a path to a
JSON file. Without --distance the camera sits at 2.5 x the largest side (the HTTP API's default orbit).

How the parameters are matched to spectravol's:

- World space. Our volume is a box centred at the origin with extent dims*spacing mm; voxel i's centre is at
  (i+0.5)*spacing - extent/2, world x/y/z = voxel i/j/k, x fastest, y up. The vtkImageData gets origin
  -extent/2 + spacing/2, so voxel centres coincide. VTK's volume bounds are the voxel *centres*, though: it
  renders the box [-extent/2 + spacing/2, extent/2 - spacing/2], half a voxel smaller on each side than ours
  (we sample the outer half-voxel shell with clamp-to-edge). Rays are ~1/dims shorter; the images differ there.
- Camera. Our orbit: eye = target + distance * (cos(el) sin(az), sin(el), cos(el) cos(az)), target = origin,
  up = (-sin(el) sin(az), cos(el), -sin(el) cos(az)), perspective with vertical field of view F degrees. Set as
  vtkCamera position / focal point / view up / view angle (vertical: UseHorizontalViewAngle off); the clipping
  range is reset to the volume's bounds so nothing is clipped.
- Sample distance. Our step is step * min(spacing) mm. mapper.SetSampleDistance(that) and the same for
  SetInteractiveSampleDistance; AutoAdjustSampleDistances off (otherwise VTK changes the image sample distance
  from the allocated render time and swaps in InteractiveSampleDistance for renders under 1 s: see
  vtkFixedPointVolumeRayCastMapper::PerImageInitialization), LockSampleDistanceToInputSpacing off (otherwise it
  derives the distance from the spacing), ImageSampleDistance = Minimum = Maximum = 1 (one ray per pixel), no
  intermixed geometry. The script reads the values back after rendering and reports them.
- Opacity units. Our alpha is the opacity of one sample at step length 1 voxel of the smallest spacing. VTK's
  scalar opacity is defined per ScalarOpacityUnitDistance of world length; we set that to min(spacing) mm and
  give VTK the same alpha values. Checked in VTK's source (vtkFixedPointVolumeRayCastMapper::UpdateColorTable):
  for composite blending the opacity table is corrected with factor = SampleDistance / ScalarOpacityUnitDistance
  as alpha' = 1 - (1 - alpha)^factor (entries with alpha <= 0.0001 are left as they are), the same correction as
  ours for a constant segment. Differences: VTK classifies the trilinearly interpolated value at each sample
  point (post-classification, 15-bit fixed-point tables sampled at integer data values, or at 32768 entries
  over [min, max] of the data when the data range exceeds 32767), while our RGBA mode pre-integrates each
  segment between its two end values; VTK samples at its own positions along the ray (no jitter).
- Data units. Our transfer function's "value" is in data units: stored value v maps to lo + v/vmax*(hi - lo)
  with the dataset's value range (lo, hi) and vmax = 255 (u8) or 65535 (u16). Pass --value-range LO,HI to get
  that mapping (for i16, [-32768, 32767] maps to [LO, HI]); without it data units are the stored values.
  Points are converted to stored units for VTK, which tabulates over the data's own min..max and clamps
  outside the points (like ours).
- Colour. Our rgb is linear sRGB, composited linearly and encoded to sRGB (IEC 61966-2-1) at the end. VTK
  composites the colours as given and writes the framebuffer without any encode, so its PNG is "linear values
  stored as 8-bit": for an image comparison apply the sRGB curve (--encode-srgb applies it to the 8-bit
  readback, which loses precision in the darks) or compare in linear space. The background is given and
  treated the same way (linear). Timings are unaffected.
- Shading. vtkVolumeProperty ShadeOn, SetAmbient(a), SetDiffuse(d), SetSpecular(s), SetSpecularPower(p) (the
  defaults are VTK's own, 0.1, 0.7, 0.2, 10, which are also ours; the peer bench passes its values explicitly).
  VTK's default light is a headlight but its AmbientColor is (0,0,0), and the volume shader multiplies Ka by the
  light's ambient colour, so the script installs its own headlight (ambient, diffuse colour 1, intensity 1). With
  the renderer's two-sided lighting (on, the default) VTK's vtkEncodedGradientShader flips normals facing away from
  the viewer, so the diffuse term is Kd * |n.l| and the specular one Ks * |n.h|^p (h = l for a headlight), as ours.
  Differences: VTK's normals are precomputed per voxel (central differences, quantised directions), its light
  direction is the camera's view direction for every pixel (all lights are directional) where ours is each ray's
  direction, and it has no gradient-magnitude fade: ours is f = 1 + w*(a + d|n.l| - 1) with w = clamp(|g|
  min_spacing / 0.05, 0, 1), so homogeneous regions stay unshaded in ours but get a + d|n.l| of a noisy normal in
  VTK (zero normals get a + d*ZeroNormalDiffuseIntensity). Interpolation linear; gradient opacity off.
- Timing. One warm-up Render() (it also builds the gradient/normal volumes and the space-leaping min/max
  volume, which VTK caches), then --frames timed calls of Render() + WaitForCompletion() with time.perf_counter
  (with --serve, one such call per `frame` command); the readback for --out is not timed. The finished ray-cast image is drawn by OpenGL (Mesa llvmpipe through EGL,
  headless), a small part of each frame. --threads sets vtkMultiThreader's global default and the mapper's
  thread count (default: os.cpu_count()).

Headless: the script sets VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow unless the caller set it (see
scripts/peer-setup for why).
"""

import argparse
import json
import math
import os
import statistics
import sys
import time

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import numpy as np  # noqa: E402

import vtkmodules.vtkRenderingOpenGL2  # noqa: E402,F401  (OpenGL render window factory)
import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: E402,F401  (ray cast image display helper)
from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy  # noqa: E402
from vtkmodules.vtkCommonCore import (  # noqa: E402
    VTK_SHORT,
    VTK_UNSIGNED_CHAR,
    VTK_UNSIGNED_SHORT,
    vtkMultiThreader,
    vtkVersion,
)
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction  # noqa: E402
from vtkmodules.vtkIOImage import vtkPNGWriter  # noqa: E402
from vtkmodules.vtkRenderingCore import (  # noqa: E402
    vtkColorTransferFunction,
    vtkLight,
    vtkRenderer,
    vtkRenderWindow,
    vtkVolume,
    vtkVolumeProperty,
    vtkWindowToImageFilter,
)
from vtkmodules.vtkRenderingVolume import vtkFixedPointVolumeRayCastMapper  # noqa: E402

DTYPES = {
    # name: (numpy little-endian dtype, VTK type, (stored min, stored max) that --value-range maps)
    "u8": ("<u1", VTK_UNSIGNED_CHAR, (0.0, 255.0)),
    "u16": ("<u2", VTK_UNSIGNED_SHORT, (0.0, 65535.0)),
    "i16": ("<i2", VTK_SHORT, (-32768.0, 32767.0)),
}


def triple(text, kind, name):
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{name}: expected three comma-separated values, got {text!r}")
    try:
        return tuple(kind(p) for p in parts)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{name}: {e}") from e


def pair(text):
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected LO,HI, got {text!r}")
    return float(parts[0]), float(parts[1])


def on_off(text):
    if text not in ("on", "off"):
        raise argparse.ArgumentTypeError(f"expected on or off, got {text!r}")
    return text == "on"


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--raw", required=True, help="raw little-endian voxels, x fastest")
    p.add_argument("--dims", required=True, type=lambda t: triple(t, int, "--dims"), help="X,Y,Z")
    p.add_argument("--dtype", required=True, choices=sorted(DTYPES))
    p.add_argument("--spacing", default=(1.0, 1.0, 1.0), type=lambda t: triple(t, float, "--spacing"),
                   help="SX,SY,SZ in mm (default 1,1,1)")
    p.add_argument("--value-range", type=pair, default=None,
                   help="LO,HI: data units of the stored range (our Volume's value_range); default: stored units")
    p.add_argument("--tf", required=True, help="transfer function JSON (or a path to a JSON file)")
    p.add_argument("--step", type=float, default=1.0, help="in units of the smallest voxel spacing (default 1)")
    p.add_argument("--width", type=int, default=512)
    p.add_argument("--height", type=int, default=512)
    p.add_argument("--azimuth", type=float, default=30.0, help="degrees (default 30)")
    p.add_argument("--elevation", type=float, default=20.0, help="degrees (default 20)")
    p.add_argument("--distance", type=float, default=None, help="mm (default 2.5 x the largest side)")
    p.add_argument("--fov", type=float, default=30.0, help="vertical field of view, degrees (default 30)")
    p.add_argument("--shade", type=on_off, default=True, help="on|off (default on)")
    p.add_argument("--ambient", type=float, default=0.1)
    p.add_argument("--diffuse", type=float, default=0.7)
    p.add_argument("--specular", type=float, default=0.2)
    p.add_argument("--specular-power", type=float, default=10.0)
    p.add_argument("--background", default=(0.0, 0.0, 0.0), type=lambda t: triple(t, float, "--background"),
                   help="r,g,b linear in 0..1 (default 0,0,0)")
    p.add_argument("--frames", type=int, default=5, help="timed frames after one warm-up (default 5)")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    p.add_argument("--out", default=None, help="PNG of the last frame")
    p.add_argument("--encode-srgb", action="store_true",
                   help="apply the sRGB curve to the 8-bit readback before writing --out")
    p.add_argument("--serve", action="store_true",
                   help="after the warm-up, render on commands from stdin (frame, save, quit) instead of --frames")
    a = p.parse_args(argv)
    if min(a.dims) < 2:
        p.error("--dims: every dimension must be at least 2 (VTK renders between voxel centres)")
    if min(a.spacing) <= 0:
        p.error("--spacing must be positive")
    if a.step <= 0 or a.width < 1 or a.height < 1 or a.frames < 1 or a.threads < 1:
        p.error("--step, --width, --height, --frames and --threads must be positive")
    if not 0 < a.fov < 180:
        p.error("--fov must be in (0, 180)")
    return a


def load_tf(text):
    if not text.lstrip().startswith("["):
        with open(text, encoding="utf-8") as f:
            text = f.read()
    points = json.loads(text)
    if not isinstance(points, list) or not points:
        raise ValueError("--tf: expected a non-empty JSON list of {value, rgb, alpha}")
    out = []
    for i, pt in enumerate(points):
        try:
            v, rgb, alpha = float(pt["value"]), [float(c) for c in pt["rgb"]], float(pt["alpha"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"--tf[{i}]: {e}") from e
        if len(rgb) != 3 or not 0.0 <= alpha <= 1.0:
            raise ValueError(f"--tf[{i}]: rgb needs 3 values and alpha must be in [0, 1]")
        out.append((v, rgb, alpha))
    return sorted(out, key=lambda p: p[0])


def load_volume(a):
    np_dtype, vtk_type, stored = DTYPES[a.dtype]
    n = a.dims[0] * a.dims[1] * a.dims[2]
    data = np.fromfile(a.raw, dtype=np_dtype)
    if data.size != n:
        raise ValueError(f"--raw: {a.raw} holds {data.size} voxels of {a.dtype}, --dims needs {n}")
    data = np.ascontiguousarray(data.astype(np_dtype[1:], copy=False))  # native byte order
    image = vtkImageData()
    image.SetDimensions(*a.dims)
    image.SetSpacing(*a.spacing)
    image.SetOrigin(*(-0.5 * d * s + 0.5 * s for d, s in zip(a.dims, a.spacing)))
    scalars = numpy_to_vtk(data, deep=1, array_type=vtk_type)
    scalars.SetName("scalars")
    image.GetPointData().SetScalars(scalars)
    return image, stored


def orbit(az_deg, el_deg, distance):
    az, el = math.radians(az_deg), math.radians(el_deg)
    eye = (distance * math.cos(el) * math.sin(az), distance * math.sin(el), distance * math.cos(el) * math.cos(az))
    up = (-math.sin(el) * math.sin(az), math.cos(el), -math.sin(el) * math.cos(az))
    return eye, up


def srgb_lut():
    x = np.arange(256) / 255.0
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.clip(np.round(y * 255.0), 0, 255).astype(np.uint8)


def main(argv):
    a = parse_args(argv)
    tf = load_tf(a.tf)
    image, stored = load_volume(a)

    # Transfer function: data units -> stored units.
    if a.value_range is not None:
        lo, hi = a.value_range
        if hi == lo:
            raise ValueError("--value-range: LO and HI must differ")
        to_stored = lambda v: stored[0] + (v - lo) / (hi - lo) * (stored[1] - stored[0])  # noqa: E731
    else:
        to_stored = lambda v: v  # noqa: E731
    ctf, otf = vtkColorTransferFunction(), vtkPiecewiseFunction()
    ctf.SetColorSpaceToRGB()
    for v, rgb, alpha in tf:
        ctf.AddRGBPoint(to_stored(v), *rgb)
        otf.AddPoint(to_stored(v), alpha)

    min_spacing = min(a.spacing)
    sample_mm = a.step * min_spacing

    vtkMultiThreader.SetGlobalDefaultNumberOfThreads(a.threads)

    mapper = vtkFixedPointVolumeRayCastMapper()
    mapper.SetInputData(image)
    mapper.SetBlendModeToComposite()
    mapper.SetNumberOfThreads(a.threads)
    mapper.AutoAdjustSampleDistancesOff()
    mapper.LockSampleDistanceToInputSpacingOff()
    mapper.SetSampleDistance(sample_mm)
    mapper.SetInteractiveSampleDistance(sample_mm)
    mapper.SetImageSampleDistance(1.0)
    mapper.SetMinimumImageSampleDistance(1.0)
    mapper.SetMaximumImageSampleDistance(1.0)
    mapper.IntermixIntersectingGeometryOff()
    mapper.SetFinalColorWindow(1.0)
    mapper.SetFinalColorLevel(0.5)

    prop = vtkVolumeProperty()
    prop.IndependentComponentsOn()
    prop.SetColor(ctf)
    prop.SetScalarOpacity(otf)
    prop.SetScalarOpacityUnitDistance(min_spacing)
    prop.DisableGradientOpacityOn()
    prop.SetInterpolationTypeToLinear()
    prop.SetShade(1 if a.shade else 0)
    prop.SetAmbient(a.ambient)
    prop.SetDiffuse(a.diffuse)
    prop.SetSpecular(a.specular)
    prop.SetSpecularPower(a.specular_power)

    volume = vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(prop)

    ren = vtkRenderer()
    ren.SetBackground(*a.background)
    ren.AddVolume(volume)
    ren.AutomaticLightCreationOff()
    ren.TwoSidedLightingOn()
    light = vtkLight()
    light.SetLightTypeToHeadlight()
    light.SetAmbientColor(1.0, 1.0, 1.0)
    light.SetDiffuseColor(1.0, 1.0, 1.0)
    light.SetSpecularColor(1.0, 1.0, 1.0)
    light.SetIntensity(1.0)
    ren.AddLight(light)

    extent_max = max(d * s for d, s in zip(a.dims, a.spacing))
    distance = a.distance if a.distance is not None else 2.5 * extent_max
    eye, up = orbit(a.azimuth, a.elevation, distance)
    cam = ren.GetActiveCamera()
    cam.ParallelProjectionOff()
    cam.UseHorizontalViewAngleOff()
    cam.SetFocalPoint(0.0, 0.0, 0.0)
    cam.SetPosition(*eye)
    cam.SetViewUp(*up)
    cam.SetViewAngle(a.fov)
    ren.ResetCameraClippingRange()

    rw = vtkRenderWindow()
    rw.SetOffScreenRendering(1)
    rw.SetMultiSamples(0)
    rw.SetSize(a.width, a.height)
    rw.AddRenderer(ren)

    t0 = time.perf_counter()
    rw.Render()
    rw.WaitForCompletion()
    warmup_ms = (time.perf_counter() - t0) * 1e3

    caps = rw.ReportCapabilities() or ""
    gl = next((l.split(":", 1)[1].strip() for l in caps.splitlines() if "renderer string" in l), None)
    notes = [
        f"render window {rw.GetClassName()}, OpenGL renderer {gl} (draws the CPU ray-cast image)",
        f"opacity unit distance {min_spacing} mm; VTK corrects alpha as 1-(1-a)^(sample/unit)",
        "VTK renders between voxel centres: the box is half a voxel smaller on each side than ours",
        "colours composited and written as given: no sRGB encode" + (" (--encode-srgb applied to the PNG)"
                                                                    if a.out and a.encode_srgb else ""),
        f"warm-up render (builds gradients and min/max volume) {warmup_ms:.1f} ms, not in frames_ms",
    ]
    if a.shade:
        notes.append(f"shading: ambient {a.ambient} + diffuse {a.diffuse}*|n.l| + specular {a.specular}*|n.h|^"
                     f"{a.specular_power} (two-sided headlight), per-voxel encoded normals, no gradient-magnitude fade")
    result = {
        "vtk_version": vtkVersion.GetVTKVersion(),
        "warmup_ms": warmup_ms,
        "threads": mapper.GetNumberOfThreads(),
        "mapper": "vtkFixedPointVolumeRayCastMapper",
        "sample_distance_mm": mapper.GetSampleDistance(),
        "image_sample_distance": mapper.GetImageSampleDistance(),
        "width": a.width,
        "height": a.height,
        "dims": list(a.dims),
        "dtype": a.dtype,
        "camera": {"position": list(cam.GetPosition()), "view_up": list(cam.GetViewUp()),
                   "view_angle": cam.GetViewAngle(), "clipping_range": list(cam.GetClippingRange())},
        "notes": notes,
    }
    if a.serve:
        return serve(rw, a, result)
    frames_ms = [timed_frame(rw) for _ in range(a.frames)]
    if a.out:
        save_png(rw, a.out, a.encode_srgb)
    result["median_ms"] = statistics.median(frames_ms)
    result["frames_ms"] = frames_ms
    reply(result)
    return 0


def timed_frame(rw):
    """One Render() + WaitForCompletion(), in ms."""
    t0 = time.perf_counter()
    rw.Render()
    rw.WaitForCompletion()
    return (time.perf_counter() - t0) * 1e3


def save_png(rw, path, encode_srgb):
    """The last frame's readback (not timed) as a PNG."""
    w2i = vtkWindowToImageFilter()
    w2i.SetInput(rw)
    w2i.SetInputBufferTypeToRGB()
    w2i.ReadFrontBufferOff()
    w2i.Update()
    out = w2i.GetOutput()
    if encode_srgb:
        pixels = vtk_to_numpy(out.GetPointData().GetScalars())
        pixels[...] = srgb_lut()[pixels]
        out.GetPointData().GetScalars().Modified()
    writer = vtkPNGWriter()
    writer.SetFileName(path)
    writer.SetInputData(out)
    writer.Write()


def reply(obj):
    json.dump(obj, sys.stdout)
    sys.stdout.write("\n")
    sys.stdout.flush()


def serve(rw, a, ready):
    """--serve: after the warm-up, answer one command per stdin line with one JSON line on stdout, so that the
    caller can alternate VTK's frames with its own (the same moment of a shared machine for both):
    `frame` renders one timed frame ({"ms"}), `save` writes --out ({"saved"}), `quit` or end of input stops."""
    reply(ready)
    for line in sys.stdin:
        command = line.strip()
        if command == "frame":
            reply({"ms": timed_frame(rw)})
        elif command == "save":
            if not a.out:
                raise ValueError("save: no --out given")
            save_png(rw, a.out, a.encode_srgb)
            reply({"saved": a.out})
        elif command == "quit":
            break
        else:
            raise ValueError(f"unknown command {command!r} (frame, save, quit)")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except (ValueError, OSError) as e:
        print(f"vtk_render.py: {e}", file=sys.stderr)
        sys.exit(2)
