// Camera maths of the view, no DOM: the server's orbit camera (shared/src/camera.rs) moved by drags, keys, the
// wheel and pinches. Every function returns a new camera and leaves its argument as it was, so the caller decides
// when the view changed. Unit-tested under Node's built-in test runner (client-web/test/).

/** Azimuth and elevation in degrees, distance in multiples of the volume's largest side, target in mm. */
export const DEFAULT_CAMERA = Object.freeze({ azimuth: 30, elevation: 20, distance: 2.5, target: Object.freeze([0, 0, 0]) });
/** The server's default vertical field of view (degrees). */
export const FOV_DEG = 30;
/** The server refuses the poles (the view direction would be parallel to the up axis). */
export const MAX_ELEVATION = 89;
export const MIN_DISTANCE = 0.2;
export const MAX_DISTANCE = 50;
/** Degrees of orbit per CSS pixel of drag. */
export const DRAG_DEG_PER_PX = 0.4;

/** A fresh copy of the default camera. */
export function defaultCamera() {
  return { ...DEFAULT_CAMERA, target: [...DEFAULT_CAMERA.target] };
}

/**
 * The camera of a dataset's `default_camera` (the API's orbit form), or the default camera where it has none or
 * has the look-at form, which the orbit controls cannot move.
 */
export function cameraFromSpec(spec) {
  const c = defaultCamera();
  if (!spec || typeof spec !== "object" || "eye" in spec) return c;
  const num = (v, fallback) => (Number.isFinite(v) ? v : fallback);
  return {
    azimuth: wrapDegrees(num(spec.azimuth_deg, c.azimuth)),
    elevation: clamp(num(spec.elevation_deg, c.elevation), -MAX_ELEVATION, MAX_ELEVATION),
    distance: clamp(num(spec.distance, c.distance), MIN_DISTANCE, MAX_DISTANCE),
    target: Array.isArray(spec.target) && spec.target.length === 3 ? spec.target.map((v) => num(v, 0)) : c.target,
  };
}

/** `deg` in [0, 360). */
export function wrapDegrees(deg) {
  return ((deg % 360) + 360) % 360;
}

function clamp(v, lo, hi) {
  return Math.max(lo, Math.min(hi, v));
}

/** Turns the camera by `dAz` degrees of azimuth (wrapped) and `dEl` of elevation (stopped short of the poles). */
export function orbit(camera, dAz, dEl) {
  return {
    ...camera,
    target: [...camera.target],
    azimuth: wrapDegrees(camera.azimuth + dAz),
    elevation: clamp(camera.elevation + dEl, -MAX_ELEVATION, MAX_ELEVATION),
  };
}

/** The orbit of a drag by (dx, dy) CSS pixels: dragging right turns the volume right, dragging down tilts it down. */
export function dragOrbit(camera, dx, dy) {
  return orbit(camera, -dx * DRAG_DEG_PER_PX, dy * DRAG_DEG_PER_PX);
}

/** Multiplies the distance by `factor` (> 1 moves away), within [MIN_DISTANCE, MAX_DISTANCE]. */
export function zoom(camera, factor) {
  if (!(factor > 0) || !Number.isFinite(factor)) return { ...camera, target: [...camera.target] };
  return { ...camera, target: [...camera.target], distance: clamp(camera.distance * factor, MIN_DISTANCE, MAX_DISTANCE) };
}

/** The zoom factor of a wheel event's `deltaY` (in pixels; lines are 16 pixels). */
export function wheelZoomFactor(deltaY, deltaMode = 0) {
  const px = deltaMode === 1 ? deltaY * 16 : deltaY;
  return Math.exp(px * 0.001);
}

/** The server's orbit basis: forward = -offset, up tilted with the elevation, right = forward x up. */
export function basis(camera) {
  const a = (camera.azimuth * Math.PI) / 180;
  const e = (camera.elevation * Math.PI) / 180;
  const forward = [-Math.cos(e) * Math.sin(a), -Math.sin(e), -Math.cos(e) * Math.cos(a)];
  const up = [-Math.sin(e) * Math.sin(a), Math.cos(e), -Math.sin(e) * Math.cos(a)];
  const right = [
    forward[1] * up[2] - forward[2] * up[1],
    forward[2] * up[0] - forward[0] * up[2],
    forward[0] * up[1] - forward[1] * up[0],
  ];
  return { forward, up, right };
}

/**
 * Moves the target so that the volume follows a drag of (dx, dy) CSS pixels in the image plane, for a volume whose
 * largest side is `extentMm` seen in a view `viewHeightPx` CSS pixels high (mm per pixel at the target's depth).
 */
export function pan(camera, dx, dy, { extentMm, viewHeightPx, fovDeg = FOV_DEG }) {
  const size = extentMm > 0 ? extentMm : 1;
  const mmPerPx = (2 * camera.distance * size * Math.tan((fovDeg * Math.PI) / 360)) / Math.max(1, viewHeightPx);
  const { up, right } = basis(camera);
  return {
    ...camera,
    target: camera.target.map((t, i) => t + (-dx * right[i] + dy * up[i]) * mmPerPx),
  };
}

/** The largest side (mm) of a dataset with `dims` and `spacing`; 1 when unknown. */
export function extentMm(meta) {
  if (!meta || !Array.isArray(meta.dims) || !Array.isArray(meta.spacing)) return 1;
  return Math.max(1e-9, ...meta.dims.map((d, i) => d * (meta.spacing[i] ?? 1)));
}

/**
 * The camera as a render request's `camera`, rounded so that the same view gives the same body (the server's frame
 * cache then answers repeats).
 */
export function cameraForRequest(camera) {
  const round = (v, digits) => Number(v.toFixed(digits));
  return {
    azimuth_deg: round(camera.azimuth, 2),
    elevation_deg: round(camera.elevation, 2),
    distance: round(camera.distance, 3),
    target: camera.target.map((v) => round(v, 2)),
  };
}
