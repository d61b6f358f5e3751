import assert from "node:assert/strict";
import { test } from "node:test";
import { caseExtent, contactAt, contactAt3d, orbitBasis, projectInEye, shaftLabels, shafts, viewPixelToWorld, worldToViewPixel } from "../shared/geometry.js";
import { lensCentrePx, pxPerMm, screenTangent } from "../shared/viewer.js";

const close = (a, b, eps = 1e-9) => a.forEach((v, i) => assert.ok(Math.abs(v - b[i]) < eps, `${a} ≠ ${b}`));

test("the case box comes from each volume's affine and shape (an LPS-ordered volume included)", () => {
  const lps = { shape: [40, 40, 40], affine: [[-2, 0, 0, 39], [0, -2, 0, 39], [0, 0, 2, -39], [0, 0, 0, 1]] };
  const [lo, hi] = caseExtent({ volumes: [lps] });
  close(lo, [-39, -39, -39]);
  close(hi, [39, 39, 39]);
  assert.throws(() => caseExtent({ volumes: [] }), /no volumes/);
});

test("a planar view's pixels and world points round-trip, as the render service's PlaneFrame defines them", () => {
  // Radiological axial, 0.5 mm per pixel: right on screen is the patient's left (-x), up is anterior (+y).
  const view = { top_left_mm: [80, 90, 12], right_mm: [-0.5, 0, 0], up_mm: [0, 0.5, 0] };
  close(viewPixelToWorld(view, 0.5, 0.5), [80, 90, 12]); // the centre of the top-left pixel
  close(viewPixelToWorld(view, 10.5, 20.5), [75, 80, 12]);
  const p = worldToViewPixel(view, [75, 80, 15]);
  close([p.col, p.row, p.depth], [10.5, 20.5, 3]);
  const contacts = [{ name: "A1", position_mm: [75, 80, 13] }, { name: "A2", position_mm: [75, 80, 20] }];
  assert.equal(contactAt(view, contacts, 11, 21)?.name, "A1");
  assert.equal(contactAt(view, contacts, 40, 40), null, "too far on screen");
  assert.equal(contactAt(view, [contacts[1]], 10.5, 20.5), null, "too far from the plane");
});

test("the 3D view's screen axes match the render service's OrbitCamera", () => {
  const front = orbitBasis(0, 0); // from the front: the patient's left (-x) on the right, superior up
  close(front.right, [-1, 0, 0]);
  close(front.up, [0, 0, 1]);
  const left = orbitBasis(90, 0); // from the patient's left: anterior on the screen's left
  close(left.right, [0, -1, 0]);
  const above = orbitBasis(0, 60);
  close(above.up, [0, -Math.sin(Math.PI / 3), Math.cos(Math.PI / 3)]);
});

test("contacts are grouped by shaft and sorted naturally (LA2 before LA10)", () => {
  const rec = { id: "r", electrodes: [{ name: "LA10" }, { name: "LA2" }, { name: "RH1", group: "RH" }, { name: "LA1" }] };
  const groups = shafts({ ieeg: [rec] });
  assert.deepEqual(groups.map((g) => g.group), ["LA", "RH"]);
  assert.deepEqual(groups[0].contacts.map((c) => c.name), ["LA1", "LA2", "LA10"]);
});

test("contact sets (3D Slicer markups) join the recordings' shafts", () => {
  const rec = { id: "r", electrodes: [{ name: "LA1" }] };
  const markups = { id: "k", electrodes: [{ name: "LA2" }, { name: "RB1", group: "RB" }] };
  const groups = shafts({ ieeg: [rec], contacts: [markups] });
  assert.deepEqual(groups.map((g) => [g.group, g.contacts.map((c) => c.name)]), [["LA", ["LA1", "LA2"]], ["RB", ["RB1"]]]);
});

test("a world point lands in a 3D view where the render service's Eye.project puts it", async () => {
  const { readFile } = await import("node:fs/promises");
  const frame = JSON.parse(await readFile(new URL("../../proto/examples/valid/frame-workstation.json", import.meta.url)));
  const view = frame.views[0];
  const p = projectInEye(view, [20, 5, 30]);
  // Eye.project of OrbitCamera.framing((0, -10, 5), 90, 30, 15) at 640 × 360 gives (273.132, 135.863); the example
  // rounds the eye to 4 decimals.
  assert.ok(Math.abs(p.col - 273.132) < 0.05 && Math.abs(p.row - 135.863) < 0.05, JSON.stringify(p));
  assert.equal(projectInEye(view, view.eye_mm.map((v, i) => v - view.eye_axes[2][i])), null, "behind the eye");
  const groups = [{ group: "LA", contacts: [{ name: "LA1", position_mm: [20, 5, 30] }, { name: "LA2", position_mm: [22, 5, 31] }] }];
  const [label] = shaftLabels(view, groups);
  const entry = projectInEye(view, [22, 5, 31]);
  assert.equal(label.text, "LA");
  assert.ok(Math.abs(label.col - entry.col) < 1e-9 && Math.abs(label.row - entry.row) < 1e-9);
  assert.equal(contactAt3d(view, groups[0].contacts, entry.col + 2, entry.row - 1).name, "LA2");
  assert.equal(contactAt3d(view, groups[0].contacts, entry.col + 40, entry.row), null);
});

test("Cardboard v2 lens centres sit 63.9 mm apart, 31.5 mm above the screen's bottom edge", () => {
  const ppm = pxPerMm(1280, 140);
  const [l, r] = [lensCentrePx(0, 1280, 640, ppm), lensCentrePx(1, 1280, 640, ppm)];
  assert.ok(Math.abs((r[0] - l[0]) / ppm - 63.9) < 1e-9);
  assert.ok(Math.abs(l[1] / ppm - 31.5) < 1e-9);
  close(screenTangent([l[0] + 39.3 * ppm, l[1]], l, ppm), [1, 0]); // 39.3 mm from the lens: tangent 1
  assert.throws(() => pxPerMm(100, 0), RangeError);
});

test("the Cardboard stream is never larger than the panel, aspect kept, sides even", async () => {
  const { streamSize } = await import("../shared/viewer.js");
  assert.deepEqual(streamSize([1280, 640], 2400, 1080), [1280, 640], "a large phone: the size asked");
  assert.deepEqual(streamSize([1280, 640], 960, 540), [960, 480], "a small panel: scaled to its width");
  assert.deepEqual(streamSize([1280, 640], 540, 960), [960, 480], "held upright: its landscape size counts");
  assert.deepEqual(streamSize([1281, 641], 0, 0), [1280, 640], "no panel size known: the size asked, even");
});
