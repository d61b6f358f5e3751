// WebXR poses as the render service takes them: the viewer's orientation (w, x, y, z) and position (mm) in the
// 'local' space, and each eye's offset in the head frame (mm) and frustum tangents, from an XRViewerPose.
import { conjugate, multiply, normalize, rotate } from "./quat.js";

/** Frustum tangents [left, right, bottom, top] of a GL projection matrix (column-major, as XRView gives it). */
export function frustumTangents(p) {
  return [(p[8] - 1) / p[0], (p[8] + 1) / p[0], (p[9] - 1) / p[5], (p[9] + 1) / p[5]];
}

const wxyz = (o) => [o.w, o.x, o.y, o.z];

/** The pose message's fields for an XRViewerPose: { orientation, position_mm, eyes } (eyes: left, then right);
 * `origin` (mm, in the reference space) is taken off the position: the head's place at the start. */
export function poseFields(viewerPose, origin = null) {
  const t = viewerPose.transform;
  const { orientation: q, position_mm: at } = rigid(t, origin);
  const head = [t.position.x, t.position.y, t.position.z];
  const inverse = conjugate(q);
  const ordered = [...viewerPose.views].sort((a, b) => (a.eye === "right") - (b.eye === "right"));
  const eyes = ordered.slice(0, 2).map((view) => {
    const p = view.transform.position;
    const offset = rotate(inverse, [p.x - head[0], p.y - head[1], p.z - head[2]]).map((v) => round(v * 1000, 3));
    return { offset_mm: offset, tan_left_right_bottom_top: frustumTangents(view.projectionMatrix).map((v) => round(v, 6)) };
  });
  return { orientation: q, position_mm: at.map((v) => round(v, 2)), eyes };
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

/** A rigid pose of an XRRigidTransform in the head's start frame: { orientation (w, x, y, z), position_mm } with
 * `origin` (mm, in the reference space) taken off the position. */
export function rigid(transform, origin = null) {
  const p = transform.position;
  return { orientation: wxyz(transform.orientation), position_mm: [p.x, p.y, p.z].map((v, i) => v * 1000 - (origin?.[i] ?? 0)) };
}

export const UNPLACED = Object.freeze({ rotation: [1, 0, 0, 0], offset_mm: [0, 0, 0] });

/** Where a grab puts the volume: the hand moved from `start` to `now` (rigid poses, mm), and the volume, at
 * `placed` ({ rotation, offset_mm }: x -> rotation·x + offset_mm) when the grab began, moves rigidly with it. */
export function grabbed(start, now, placed = UNPLACED) {
  const turn = normalize(multiply(now.orientation, conjugate(start.orientation)));
  const shift = rotate(turn, start.position_mm).map((v, i) => now.position_mm[i] - v);
  const moved = rotate(turn, placed.offset_mm).map((v, i) => v + shift[i]);
  return { rotation: normalize(multiply(turn, placed.rotation)).map((v) => round(v, 7)), offset_mm: moved.map((v) => round(v, 2)) };
}

/** Where a ray (origin, unit direction) meets a panel ({ centre, right, up: unit axes, size: [width, height] }, in
 * one unit of length): [u, v] from the panel's bottom-left corner (0 to 1), or null when it passes by or behind. */
export function panelHit(panel, origin, direction) {
  const normal = cross(panel.right, panel.up);
  const facing = dot(direction, normal);
  if (Math.abs(facing) < 1e-9) return null;
  const t = dot(panel.centre.map((v, i) => v - origin[i]), normal) / facing;
  if (t <= 0) return null;
  const rel = origin.map((v, i) => v + t * direction[i] - panel.centre[i]);
  const uv = [dot(rel, panel.right) / panel.size[0] + 0.5, dot(rel, panel.up) / panel.size[1] + 0.5];
  return uv.every((v) => v >= 0 && v <= 1) ? uv : null;
}

const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];

/** Each eye's move since the frame on screen was rendered, for planar reprojection (shared/reproject.js): the eye
 * now in the rendered eye's frame (mm) and the distance ahead of the rendered eye of the plane through `centre`
 * (world mm, the volume's centre; at least 100 mm). `meta` the frame message, `thenMm` the head's position it was
 * rendered for, `now` this XR frame's pose fields (orientation, position_mm, eyes). Null without what it needs. */
export function eyeMoves(meta, thenMm, now, centre) {
  if (!thenMm || !centre || meta?.views?.length !== 2 || now.eyes?.length !== 2) return null;
  const back = conjugate(meta.orientation);
  return meta.views.map((view, k) => {
    const offset = now.eyes[k].offset_mm;
    const before = rotate(meta.orientation, offset).map((v, i) => v + thenMm[i]);
    const after = rotate(now.orientation, offset).map((v, i) => v + now.position_mm[i]);
    const forward = view.eye_axes[2];
    const depth = dot(centre.map((v, i) => v - view.eye_mm[i]), forward);
    return { shift_mm: rotate(back, after.map((v, i) => v - before[i])), depth_mm: Math.max(100, depth) };
  });
}
