// DeviceOrientation → head quaternion, against poses worked out by hand (see each case).
import assert from "node:assert/strict";
import test from "node:test";

import { axisAngle, conjugate, forward, fromDeviceOrientation, matrix, multiply, up } from "../shared/quat.js";

const close = (a, b, eps = 1e-9) => a.every((v, i) => Math.abs(v - b[i]) < eps);
const sameRotation = (a, b) => close(a, b) || close(a, b.map((v) => -v)); // q and -q are one rotation

test("upright, content the right way up, looking north: identity in every screen orientation", () => {
  // The device's own axes in each case (x right edge, y top edge, z out of the screen), facing north:
  // portrait: (0, 90, 0); landscape with the top to the west: (90, 0, -90); to the east: (-90, 0, 90);
  // upside down: (180, -90, 0).
  const cases = [
    [[0, 90, 0], 0],
    [[90, 0, -90], 90],
    [[-90, 0, 90], 270],
    [[-90, 0, 90], -90],
    [[180, -90, 0], 180],
  ];
  for (const [[alpha, beta, gamma], screen] of cases) {
    const q = fromDeviceOrientation(alpha, beta, gamma, screen);
    assert.ok(sameRotation(q, [1, 0, 0, 0]), `alpha ${alpha} beta ${beta} gamma ${gamma} screen ${screen}: ${q}`);
  }
});

test("flat on a table, screen up: looking straight down, the top of the screen to the north", () => {
  const q = fromDeviceOrientation(0, 0, 0, 0);
  assert.ok(close(forward(q), [0, -1, 0]), `forward ${forward(q)}`);
  assert.ok(close(up(q), [0, 0, -1]), `up ${up(q)}`); // north is -z in the y-up world
});

test("turning to the left (alpha grows counter-clockwise seen from above) turns the view west", () => {
  const q = fromDeviceOrientation(30, 90, 0, 0);
  const s = Math.sin(Math.PI / 6);
  const c = Math.cos(Math.PI / 6);
  assert.ok(close(forward(q), [-s, 0, -c]), `forward ${forward(q)}`);
  assert.ok(close(up(q), [0, 1, 0]));
});

test("tilting the head up (beta beyond 90) raises the view", () => {
  const q = fromDeviceOrientation(0, 120, 0, 0);
  const f = forward(q);
  assert.ok(Math.abs(f[1] - Math.sin(Math.PI / 6)) < 1e-9 && f[2] < 0, `forward ${f}`);
});

test("quaternion algebra: product, conjugate and matrix agree", () => {
  const a = axisAngle([0, 1, 0], 0.7);
  const b = axisAngle([1, 0, 0], -0.3);
  const ab = matrix(multiply(a, b));
  const ma = matrix(a);
  const mb = matrix(b);
  for (let i = 0; i < 3; i++)
    for (let j = 0; j < 3; j++) {
      const expected = ma[i][0] * mb[0][j] + ma[i][1] * mb[1][j] + ma[i][2] * mb[2][j];
      assert.ok(Math.abs(ab[i][j] - expected) < 1e-12);
    }
  assert.ok(close(multiply(a, conjugate(a)), [1, 0, 0, 0]));
});
