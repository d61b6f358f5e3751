import assert from "node:assert/strict";
import { test } from "node:test";
import { hudPixel, labelPlacements, menuItems, reticleContact } from "../cardboard/overlay.js";
import { axisAngle } from "../shared/quat.js";

// A Cardboard frame message: two eyes 320 × 320 side by side, each looking along +y (anterior) from 200 mm behind
// the origin, 90° wide; the left eye 32 mm left of the right one.
const eye = (x, offset) => ({
  view: offset ? "right-eye" : "left-eye", x: offset, y: 0, width: 320, height: 320,
  tan_left_right_bottom_top: [-1, 1, -1, 1], eye_mm: [x, -200, 0], eye_axes: [[1, 0, 0], [0, 0, 1], [0, 1, 0]],
});
const META = { orientation: [1, 0, 0, 0], views: [eye(-16, 0), eye(16, 320)] };

test("shaft names sit at each shaft's entry in both eyes, with the eyes' parallax", () => {
  const groups = [{ group: "LA", contacts: [{ name: "LA1", position_mm: [0, 0, 0] }, { name: "LA2", position_mm: [0, 0, 20] }] }];
  const [left, right] = labelPlacements(META, groups);
  // LA2 (the entry, the highest number) is 200 mm ahead, 20 mm up: tan 0.1 above the centre of each eye.
  assert.equal(left.text, "LA");
  assert.ok(Math.abs(left.y - (160 - 0.1 * 160)) < 1e-9 && Math.abs(right.y - left.y) < 1e-9, `${left.y} ${right.y}`);
  // 16 mm right of the left eye: tan 0.08, so 12.8 px right of its centre; in the right eye as far left.
  assert.ok(Math.abs(left.x - (160 + 12.8)) < 1e-9, `left ${left.x}`);
  assert.ok(Math.abs(right.x - (320 + 160 - 12.8)) < 1e-9, `right ${right.x}`);
  assert.deepEqual(labelPlacements({ views: [] }, groups), []);
});

test("the reticle names the contact it points at now, through the timewarp from the frame's pose", () => {
  const ahead = { name: "LH2", position_mm: [-16, 0, 0] }; // straight ahead of the left eye
  const tan10 = Math.tan((10 * Math.PI) / 180);
  const leftward = { name: "LH7", position_mm: [-16 - 200 * tan10, 0, 0] }; // 10° to the left of it
  const contacts = [ahead, leftward];
  assert.equal(reticleContact(META, [1, 0, 0, 0], contacts)?.name, "LH2");
  // The head turned 10° left since the frame was rendered: the reticle now points at LH7 in that frame.
  assert.equal(reticleContact(META, axisAngle([0, 1, 0], (10 * Math.PI) / 180), contacts)?.name, "LH7");
  assert.equal(reticleContact(META, axisAngle([0, 1, 0], (5 * Math.PI) / 180), contacts), null, "between them: none");
  assert.equal(reticleContact({ orientation: [1, 0, 0, 0], views: [{ ...META.views[0], eye_mm: undefined }] }, [1, 0, 0, 0], contacts), null);
});

test("the ring menu has the activity switch only when the session has the activity layer, evenly spaced", () => {
  const volumes = [{ index: 0, modality: "MR" }, { index: 1, modality: "CT" }];
  const four = menuItems(volumes);
  assert.deepEqual(four.map((i) => i.id), ["layer", "play", "crop", "recenter"]);
  assert.deepEqual(four.map((i) => i.at), [[0, 0.2], [0.2, 0], [0, -0.2], [-0.2, 0]], "the four stay where they were");
  const five = menuItems([...volumes, { index: 2, modality: "ACTIVITY" }]);
  assert.deepEqual(five.map((i) => i.id), ["layer", "play", "crop", "activity", "recenter"]);
  for (const [k, a] of five.entries()) {
    assert.ok(Math.abs(Math.hypot(...a.at) - 0.2) < 1e-6);
    const b = five[(k + 1) % 5].at;
    assert.ok(Math.hypot(a.at[0] - b[0], a.at[1] - b[1]) > 0.2, "items further apart than the reticle's reach");
  }
});

test("the HUD's canvas spans ±0.6 in tangent round the lens axis, up being up", () => {
  assert.deepEqual(hudPixel(0, 0, 512), [256, 256]);
  assert.deepEqual(hudPixel(0.6, 0.6, 512), [512, 0]);
  assert.deepEqual(hudPixel(-0.6, -0.6, 512), [0, 512]);
});
