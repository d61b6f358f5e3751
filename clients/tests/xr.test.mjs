// WebXR poses as the headset page sends them: frustum tangents from a projection matrix, eye offsets in the head
// frame, positions relative to where the head started, and the stream's size for a recommended framebuffer.
import assert from "node:assert/strict";
import { test } from "node:test";
import { axisAngle, rotate } from "../shared/quat.js";
import { eyeMoves, frustumTangents, grabbed, panelHit, poseFields, streamSizeFor } from "../shared/xr.js";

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

const close = (a, b, tol, what) => a.forEach((v, i) => assert.ok(Math.abs(v - b[i]) < tol, `${what}: ${a} vs ${b}`));

test("a grab moves the volume rigidly with the hand, from where an earlier grab left it", () => {
  // The hand turns 90° about up round its own place (300 mm right of the start) and moves 100 mm forward.
  const start = { orientation: [1, 0, 0, 0], position_mm: [300, 0, 0] };
  const turn = axisAngle([0, 1, 0], Math.PI / 2);
  const now = { orientation: turn, position_mm: [300, 0, -100] };
  const placed = { rotation: [1, 0, 0, 0], offset_mm: [0, 50, 0] }; // an earlier grab lifted it 50 mm
  const p = grabbed(start, now, placed);
  // A point of the volume at x (before this grab at x + 50 mm up) goes where the hand takes it.
  for (const x of [[0, 0, -450], [10, 20, -400], [300, 0, 0]]) {
    const before = [x[0], x[1] + 50, x[2]];
    const rel = before.map((v, i) => v - start.position_mm[i]);
    const want = rotate(turn, rel).map((v, i) => v + now.position_mm[i]);
    const got = rotate(p.rotation, x).map((v, i) => v + p.offset_mm[i]);
    close(got, want, 0.02, `point ${x}`);
  }
  close(grabbed(start, start, placed).offset_mm, placed.offset_mm, 1e-9, "a hand that stays puts nothing elsewhere");
});

test("a ray meets the panel at its (u, v) and misses it beside or behind", () => {
  const panel = { centre: [0, 1, -0.5], right: [1, 0, 0], up: [0, 1, 0], size: [0.2, 0.1] };
  close(panelHit(panel, [0.05, 1.025, 0], [0, 0, -1]), [0.75, 0.75], 1e-12, "in front");
  assert.equal(panelHit(panel, [0.2, 1, 0], [0, 0, -1]), null, "beside");
  assert.equal(panelHit(panel, [0, 1, 0], [0, 0, 1]), null, "behind");
});

test("an eye's move since its frame is given in the rendered eye's frame, with the volume's depth ahead of it", () => {
  const turned = axisAngle([0, 1, 0], Math.PI / 2); // rendered facing 90° left: the head's right is the reference's -z
  const view = (x) => ({ eye_mm: [x, 450, 0], eye_axes: [[-1, 0, 0], [0, 0, 1], [0, -1, 0]] });
  const meta = { orientation: turned, views: [view(32), view(-32)] };
  const eyes = [{ offset_mm: [-32, 0, 0] }, { offset_mm: [32, 0, 0] }];
  const now = { orientation: turned, position_mm: [0, 0, -20], eyes }; // 20 mm along -z: to the head's right
  const moves = eyeMoves(meta, [0, 0, 0], now, [0, 0, 0]);
  for (const m of moves) {
    close(m.shift_mm, [20, 0, 0], 1e-9, "shift");
    assert.equal(m.depth_mm, 450);
  }
  assert.equal(eyeMoves(meta, null, now, [0, 0, 0]), null, "no rendered position: rotation only");
});
