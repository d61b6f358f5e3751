// WebXR poses as the render service takes them: the viewer's orientation (w, x, y, z) and position (mm) in the
// 'local' space, and each eye's offset in the head frame (mm) and frustum tangents, from an XRViewerPose.
import { conjugate, rotate } from "./quat.js";

/** Frustum tangents [left, right, bottom, top] of a GL projection matrix (column-major, as XRView gives it). */
export function frustumTangents(p) {
  return [(p[8] - 1) / p[0], (p[8] + 1) / p[0], (p[9] - 1) / p[5], (p[9] + 1) / p[5]];
}

const wxyz = (o) => [o.w, o.x, o.y, o.z];

/** The pose message's fields for an XRViewerPose: { orientation, position_mm, eyes } (eyes: left, then right);
 * `origin` (mm, in the reference space) is taken off the position: the head's place at the start. */
export function poseFields(viewerPose, origin = null) {
  const t = viewerPose.transform;
  const q = wxyz(t.orientation);
  const head = [t.position.x, t.position.y, t.position.z];
  const inverse = conjugate(q);
  const ordered = [...viewerPose.views].sort((a, b) => (a.eye === "right") - (b.eye === "right"));
  const eyes = ordered.slice(0, 2).map((view) => {
    const p = view.transform.position;
    const offset = rotate(inverse, [p.x - head[0], p.y - head[1], p.z - head[2]]).map((v) => round(v * 1000, 3));
    return { offset_mm: offset, tan_left_right_bottom_top: frustumTangents(view.projectionMatrix).map((v) => round(v, 6)) };
  });
  const at = head.map((v, i) => round(v * 1000 - (origin?.[i] ?? 0), 2));
  return { orientation: q, position_mm: at, eyes };
}

/** The stream's size for a headset's recommended framebuffer (both eyes side by side): scaled to at most
 * `maxPixels`, each eye an even width, the height even. */
export function streamSizeFor(width, height, maxPixels) {
  const s = Math.min(1, Math.sqrt(maxPixels / (width * height)));
  const even = (v, m) => Math.max(m, Math.floor(v / m) * m);
  return [even(width * s, 4), even(height * s, 2)];
}

function round(v, digits) {
  const k = 10 ** digits;
  return Math.round(v * k) / k;
}
