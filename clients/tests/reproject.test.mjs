// The timewarp matrix and the lens distortion.
import assert from "node:assert/strict";
import test from "node:test";

import { CARDBOARD_V2, distort, distortRadius, undistort } from "../shared/distortion.js";
import { axisAngle, conjugate, multiply, rotate } from "../shared/quat.js";
import { apply, reprojectionMatrix } from "../shared/reproject.js";

const FRUSTUM = [-Math.tan((50 * Math.PI) / 180), Math.tan((40 * Math.PI) / 180), -1, 1]; // a left eye
const WIDTH = 1280; // one eye's pixels

test("equal poses: the identity (every texel samples itself)", () => {
  const q = axisAngle([0.3, 0.9, 0.3].map((v) => v / Math.hypot(0.3, 0.9, 0.3)), 0.8);
  const m = reprojectionMatrix(q, q, FRUSTUM);
  for (const p of [[0, 0], [0.5, 0.5], [0.9, 0.1], [0.2, 0.7]]) {
    const [s, t] = apply(m, p);
    assert.ok(Math.abs(s - p[0]) < 1e-12 && Math.abs(t - p[1]) < 1e-12, `${p} → ${[s, t]}`);
  }
});

test("a 5° head turn to the left shifts the old image right by the expected pixels", () => {
  const rendered = [1, 0, 0, 0];
  const yaw = (5 * Math.PI) / 180;
  const now = multiply(rendered, axisAngle([0, 1, 0], yaw)); // turned left about the head's up axis
  const m = reprojectionMatrix(rendered, now, FRUSTUM);
  const [l, r] = FRUSTUM;
  const centre = -l / (r - l); // the texture s where the view direction (u = 0) lies
  const [s, t] = apply(m, [centre, 0.5]);
  // What is straight ahead now was at u = -tan(5°) when rendered: left of where we sample it, so the content
  // moves right on screen by tan(5°) / (r - l) of the eye's width.
  const expected = centre - Math.tan(yaw) / (r - l);
  assert.ok(Math.abs(s - expected) < 1e-12 && Math.abs(t - 0.5) < 1e-12, `${s} vs ${expected}`);
  const pixels = (centre - s) * WIDTH;
  assert.ok(Math.abs(pixels - (Math.tan(yaw) / (r - l)) * WIDTH) < 1e-6 && pixels > 30, `${pixels} px`);
});

test("a point behind the rendered eye has no sample", () => {
  const m = reprojectionMatrix([1, 0, 0, 0], axisAngle([0, 1, 0], Math.PI), FRUSTUM);
  assert.equal(apply(m, [0.5, 0.5]), null);
});

test("lens distortion round trip, and its growth with radius", () => {
  for (let r = 0; r <= 1.5; r += 0.01) {
    for (const a of [0, 0.7, 2.1, -1.3]) {
      const p = [r * Math.cos(a), r * Math.sin(a)];
      const back = undistort(distort(p));
      assert.ok(Math.hypot(back[0] - p[0], back[1] - p[1]) < 1e-12, `${p} → ${back}`);
    }
  }
  assert.ok(Math.abs(distortRadius(1) - (1 + CARDBOARD_V2.k1 + CARDBOARD_V2.k2)) < 1e-15);
  assert.deepEqual(distort([0, 0]), [0, 0]);
});

/** Texture coordinates (s, t) of a point (mm) seen by an eye at `eye` turned by `q` (head frame: x right, y up,
 * looking along -z) with a frustum [l, r, b, t]: the pinhole projection itself. */
function project(point, eye, q, [l, r, b, t]) {
  const rel = rotate(conjugate(q), point.map((v, i) => v - eye[i]));
  const [u, v] = [rel[0] / -rel[2], rel[1] / -rel[2]];
  return [(u - l) / (r - l), (v - b) / (t - b)];
}

test("an eye that moved samples the point of the plane it sees where the rendered eye saw it", () => {
  const rendered = axisAngle([0, 1, 0], 0.2);
  const now = multiply(rendered, axisAngle([1, 0, 0], -0.05)); // and looking a little down
  const eyeThen = [10, 0, 0];
  const eyeNow = [24, -6, 9]; // 14 mm right, 6 mm down, 9 mm back: in the reference space
  const shift = rotate(conjugate(rendered), eyeNow.map((v, i) => v - eyeThen[i]));
  const depth = 450;
  const m = reprojectionMatrix(rendered, now, FRUSTUM, FRUSTUM, { shift_mm: shift, depth_mm: depth });
  // Points of the plane 450 mm ahead of the rendered eye, facing it: each seen now lands on where it was rendered.
  for (const [u, v] of [[0, 0], [-0.3, 0.2], [0.4, -0.5]]) {
    const point = rotate(rendered, [u * depth, v * depth, -depth]).map((x, i) => x + eyeThen[i]);
    const got = apply(m, project(point, eyeNow, now, FRUSTUM));
    const want = project(point, eyeThen, rendered, FRUSTUM);
    assert.ok(Math.hypot(got[0] - want[0], got[1] - want[1]) * WIDTH < 1e-6, `${got} vs ${want}`);
  }
  // 90 mm nearer than the plane the parallax is left over: δ·Δ / (d (d − Δ)) in tangent, about 0.9 px here.
  const near = rotate(rendered, [0, 0, -(depth - 90)]).map((x, i) => x + eyeThen[i]);
  const got = apply(m, project(near, eyeNow, now, FRUSTUM));
  const want = project(near, eyeThen, rendered, FRUSTUM);
  const px = Math.abs(got[0] - want[0]) * WIDTH;
  const [l, r] = FRUSTUM;
  const predicted = ((14 * 90) / (depth * (depth - 90)) / (r - l)) * WIDTH;
  assert.ok(Math.abs(px - predicted) < 0.35 * predicted, `${px} px left, predicted about ${predicted} px`);
  // Without the shift the whole picture would be off by the head's move: 14 mm at 450 mm.
  const rotational = apply(reprojectionMatrix(rendered, now, FRUSTUM), project(near, eyeNow, now, FRUSTUM));
  assert.ok(Math.abs(rotational[0] - want[0]) * WIDTH > 3 * px, "the shift makes no difference");
});
