// Timewarp: where, in the frame rendered with one head pose, to sample for the head pose of now. Rotational for
// Cardboard; a headset's eye that also moved is reprojected through a plane facing the rendered eye (planar
// reprojection: exact for what lies at the plane's depth, a parallax error growing with the distance from it).
import { matrix } from "./quat.js";

/** R_r^T · R_c: the current head frame's directions expressed in the rendered head frame. */
export function relativeRotation(qRendered, qCurrent) {
  const r = matrix(qRendered);
  const c = matrix(qCurrent);
  const out = [[0, 0, 0], [0, 0, 0], [0, 0, 0]];
  for (let i = 0; i < 3; i++)
    for (let j = 0; j < 3; j++) out[i][j] = r[0][i] * c[0][j] + r[1][i] * c[1][j] + r[2][i] * c[2][j];
  return out;
}

function mul(a, b) {
  return a.map((row) => [0, 1, 2].map((j) => row[0] * b[0][j] + row[1] * b[1][j] + row[2] * b[2][j]));
}

/** Tangent space (u, v, 1) → texture (s, t, 1) of an eye's viewport; frustum = [left, right, bottom, top] tangents. */
export function tangentToTexture([l, r, b, t]) {
  return [[1 / (r - l), 0, -l / (r - l)], [0, 1 / (t - b), -b / (t - b)], [0, 0, 1]];
}

export function textureToTangent([l, r, b, t]) {
  return [[r - l, 0, l], [0, t - b, b], [0, 0, 1]];
}

/**
 * The 3×3 matrix taking homogeneous texture coordinates (s, t, 1) of the eye's view now (t from the bottom, as
 * GL textures) to those of the rendered frame's eye: sample the video at (x/z, y/z) of M·(s, t, 1). The eye
 * looks along -z, so directions are (u, v, -1): the sign flips around the rotation keep the homogeneous form.
 * `moved` ({ shift_mm: the eye now in the rendered eye's frame, depth_mm: the plane's distance ahead of the
 * rendered eye }) adds the plane's parallax: X_rendered = (I + c nᵀ / (d − nᵀc)) · R · X_now, n = (0, 0, −1).
 */
export function reprojectionMatrix(qRendered, qCurrent, frustumRendered, frustumCurrent = frustumRendered, moved = null) {
  let rel = relativeRotation(qRendered, qCurrent);
  if (moved) {
    const [cx, cy, cz] = moved.shift_mm;
    const k = 1 / (moved.depth_mm + cz);
    rel = mul([[1, 0, -cx * k], [0, 1, -cy * k], [0, 0, 1 - cz * k]], rel);
  }
  const flip = [[1, 0, 0], [0, 1, 0], [0, 0, -1]];
  return mul(mul(tangentToTexture(frustumRendered), mul(flip, mul(rel, flip))), textureToTangent(frustumCurrent));
}

/** Apply a reprojection matrix to texture coordinates (s, t); null when the point is behind the rendered eye. */
export function apply(m, [s, t]) {
  const x = m[0][0] * s + m[0][1] * t + m[0][2];
  const y = m[1][0] * s + m[1][1] * t + m[1][2];
  const z = m[2][0] * s + m[2][1] * t + m[2][2];
  return z > 1e-9 ? [x / z, y / z] : null;
}
