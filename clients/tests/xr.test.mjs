// WebXR poses as the headset page sends them: frustum tangents from a projection matrix, eye offsets in the head
// frame, positions relative to where the head started, and the stream's size for a recommended framebuffer.
import assert from "node:assert/strict";
import { test } from "node:test";
import { frustumTangents, poseFields, streamSizeFor } from "../shared/xr.js";

/** A GL projection (column-major) for tangents l, r, b, t at near 0.1, far 100, as XRView.projectionMatrix. */
function projection(l, r, b, t, n = 0.1, f = 100) {
  const [L, R, B, T] = [l * n, r * n, b * n, t * n];
  const m = new Array(16).fill(0);
  m[0] = (2 * n) / (R - L); m[5] = (2 * n) / (T - B); m[8] = (R + L) / (R - L); m[9] = (T + B) / (T - B);
  m[10] = -(f + n) / (f - n); m[11] = -1; m[14] = (-2 * f * n) / (f - n);
  return m;
}

test("the tangents of an asymmetric frustum come back from its projection matrix", () => {
  const got = frustumTangents(projection(-1.2, 0.9, -1.1, 0.95));
  [-1.2, 0.9, -1.1, 0.95].forEach((want, i) => assert.ok(Math.abs(got[i] - want) < 1e-12, `${i}: ${got[i]}`));
});

test("eyes are offsets in the head frame, left first; positions are taken from the start", () => {
  const s = Math.SQRT1_2; // the head turned 90° left about y: its right is the world's -z
  const orientation = { w: s, x: 0, y: s, z: 0 };
  const at = (x, y, z) => ({ position: { x, y, z }, orientation });
  const pose = { transform: at(1, 1.6, 0), views: [
    { eye: "right", transform: at(1, 1.6, -0.032), projectionMatrix: projection(-1, 1.1, -1, 1) },
    { eye: "left", transform: at(1, 1.6, 0.032), projectionMatrix: projection(-1.1, 1, -1, 1) },
  ] };
  const f = poseFields(pose, [1000, 1600, 0]);
  assert.deepEqual(f.orientation, [s, 0, s, 0]);
  assert.deepEqual(f.position_mm, [0, 0, 0]);
  const close = (a, b) => a.every((v, i) => Math.abs(v - b[i]) < 1e-6);
  assert.ok(close(f.eyes[0].offset_mm, [-32, 0, 0]), JSON.stringify(f.eyes[0]));
  assert.ok(close(f.eyes[1].offset_mm, [32, 0, 0]), JSON.stringify(f.eyes[1]));
  assert.ok(close(f.eyes[0].tan_left_right_bottom_top, [-1.1, 1, -1, 1]));
});

test("a Quest-sized framebuffer is scaled to the service's pixel budget, eyes even", () => {
  const [w, h] = streamSizeFor(4128, 2208, 2560 * 1440);
  assert.ok(w * h <= 2560 * 1440 && w % 4 === 0 && h % 2 === 0, `${w}×${h}`);
  assert.ok(Math.abs(w / h - 4128 / 2208) < 0.01, `aspect ${w / h}`);
  assert.deepEqual(streamSizeFor(1280, 640, 2560 * 1440), [1280, 640]);
});
