// The "Register…" panel's pure parts: the found matrix as degrees and millimetres in a sentence, the result's
// summary, the progress line, failures in words with their code, the default moving and fixed volumes, the layer
// the overlay slider drives, and the notes of registered volumes.
import assert from "node:assert/strict";
import { readdirSync, readFileSync } from "node:fs";
import { dirname, join } from "node:path";
import test from "node:test";
import { fileURLToPath } from "node:url";

import {
  axisWords, defaultPair, ERROR_WORDS, errorText, importCentre, jobLine, optionLabel, overlayIndex, registeredNotes,
  resultSummary, rigidParts, shiftWords, transformSentence,
} from "../workstation/register.js";

const rad = (deg) => (deg * Math.PI) / 180;

/** A rotation of `deg` about the unit `axis` (Rodrigues) with translation `t`, as a row-major 4×4. */
function rigid(deg, axis, t) {
  const [x, y, z] = axis;
  const c = Math.cos(rad(deg));
  const s = Math.sin(rad(deg));
  const k = 1 - c;
  return [
    [c + x * x * k, x * y * k - z * s, x * z * k + y * s, t[0]],
    [y * x * k + z * s, c + y * y * k, y * z * k - x * s, t[1]],
    [z * x * k - y * s, z * y * k + x * s, c + z * z * k, t[2]],
    [0, 0, 0, 1],
  ];
}

const close = (a, b, tol = 1e-9) => assert.ok(Math.abs(a - b) <= tol, `${a} ≠ ${b}`);
const closeAll = (a, b, tol = 1e-9) => a.forEach((v, i) => close(v, b[i], tol));

test("a rigid matrix gives back its angle, axis and translation", () => {
  const axis = [2, -3, 6].map((v) => v / 7);
  for (const deg of [0.5, 8, 30, 90, 135, 179]) {
    const parts = rigidParts(rigid(deg, axis, [6, -4, 5]));
    close(parts.angleDeg, deg, 1e-6);
    closeAll(parts.axis, axis, 1e-6);
    closeAll(parts.translationMm, [6, -4, 5]);
    close(parts.distanceMm, Math.hypot(6, -4, 5));
  }
  const negative = rigidParts(rigid(-20, [0, 0, 1], [0, 0, 0])); // -20° about +S is 20° about -S
  close(negative.angleDeg, 20, 1e-9);
  closeAll(negative.axis, [0, 0, -1]);
  const half = rigidParts(rigid(180, [0, 1, 0], [0, 0, 0])); // a half turn: the axis from R + I
  close(half.angleDeg, 180, 1e-6);
  closeAll(half.axis.map(Math.abs), [0, 1, 0], 1e-6);
  const none = rigidParts(rigid(0, [1, 0, 0], [0, 0, 0]));
  assert.equal(none.angleDeg, 0);
  assert.equal(none.distanceMm, 0);
});

test("axes and shifts read as anatomy", () => {
  assert.equal(axisWords([0, 0, 1]), "about the inferior–superior axis (R +0.00, A +0.00, S +1.00)");
  assert.equal(axisWords([-0.95, 0.31, 0]), "about the left–right axis (R −0.95, A +0.31, S +0.00)");
  assert.equal(axisWords([0.6, 0.8, 0]), "about the axis (R +0.60, A +0.80, S +0.00)");
  assert.equal(shiftWords([6, -4, 5]), "6.0 mm right, 4.0 mm posterior, 5.0 mm superior");
  assert.equal(shiftWords([-1.26, 0.01, -0.5]), "1.3 mm left, 0.5 mm inferior");
  assert.equal(shiftWords([0, 0.04, 0]), "none");
});

test("the transform in one sentence, with how far the volume's centre moved", () => {
  const m = rigid(8, [0, 0, 1], [6, -4, 5]);
  assert.equal(transformSentence(m),
    "Rotated 8.0° about the inferior–superior axis (R +0.00, A +0.00, S +1.00) and translated 8.8 mm "
    + "(6.0 mm right, 4.0 mm posterior, 5.0 mm superior).");
  // 8° about S through the origin carries a centre 50 mm to the right by 2·50·sin 4° (7.0 mm) as well
  const centre = [50, 0, 0];
  const moved = Math.hypot(50 * Math.cos(rad(8)) + 6 - 50, 50 * Math.sin(rad(8)) - 4, 5);
  assert.ok(transformSentence(m, centre).endsWith(`; its centre moved ${moved.toFixed(1)} mm.`), transformSentence(m, centre));
  assert.equal(transformSentence(rigid(0.01, [1, 0, 0], [0, 0, 0.01])), "Not rotated and not translated.");
  assert.match(transformSentence(rigid(12, [1, 0, 0], [0, 0, 0])), /^Rotated 12\.0° about the left–right axis .* and not translated\.$/);
});

const CT = {
  id: "c".repeat(16), label: "Post-implant CT", modality: "CT", shape: [11, 21, 31],
  affine: rigid(8, [0, 0, 1], [1, 2, 3]), affine_original: [[2, 0, 0, -10], [0, 2, 0, -20], [0, 0, 2, -30], [0, 0, 0, 1]],
  registration: { fixed_volume_id: "a".repeat(16), method: "rigid", matrix: rigid(8, [0, 0, 1], [6, -4, 5]),
    metric: -0.84213, overlap: 0.973, iterations: 87, seconds: 4.24, warnings: ["the CT covers part of the MR only"] },
};
const MR = { id: "a".repeat(16), label: "T1 MPRAGE", modality: "MR", shape: [48, 48, 48], affine: rigid(0, [1, 0, 0], [0, 0, 0]) };

test("a done registration: headline, transform, measures and warnings", () => {
  closeAll(importCentre(CT), [0, 0, 0]); // the import's grid is centred on the origin
  closeAll(importCentre({ ...CT, affine_original: undefined, affine: [[1, 0, 0, 5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]] }), [10, 10, 15]);
  const s = resultSummary(CT, "T1 MPRAGE");
  assert.equal(s.headline, "Post-implant CT registered onto T1 MPRAGE in 4.2 s.");
  assert.equal(s.transform, `${transformSentence(CT.registration.matrix).slice(0, -1)}; its centre moved 8.8 mm.`);
  assert.equal(s.measures, "Mattes mutual information −0.842 (lower is better) · overlap 97% · 87 iterations");
  assert.deepEqual(s.warnings, ["the CT covers part of the MR only"]);
});

test("the progress line: the job's message and percentage, never 100 before done", () => {
  assert.equal(jobLine({ state: "queued", progress: 0, message: "" }), "Waiting to start · 0%");
  assert.equal(jobLine({ state: "running", progress: 0.42, message: "level 2 of 3: iteration 40" }), "Level 2 of 3: iteration 40 · 42%");
  assert.equal(jobLine({ state: "running", progress: 0.999, message: "measuring the overlap" }), "Measuring the overlap · 99%");
  assert.equal(jobLine({ state: "done", progress: 1, message: "done" }), "Done · 100%");
  assert.equal(jobLine({ state: "failed", progress: 0.3, message: "", error: { code: "no_overlap" } }), "Failed at 30%");
  assert.equal(jobLine({ state: "failed", progress: 0.3, message: "", error: { code: "cancelled" } }), "Cancelled at 30%");
});

test("failures in words, with the service's code", () => {
  const failed = (code, message) => ({ state: "failed", message: "failed", error: { code, message } });
  assert.equal(errorText(failed("no_overlap", "overlap 3% is under 20%; final metric −0.01")),
    `The registration failed: ${ERROR_WORDS.no_overlap}: overlap 3% is under 20%; final metric −0.01 (no_overlap)`);
  assert.equal(errorText(failed("registration_failed", "the optimiser diverged")),
    "The registration failed: no alignment was found: the optimiser diverged (registration_failed)");
  assert.equal(errorText(failed("cancelled", "cancelled (the job was deleted) before it ended; nothing of it was kept")),
    "Cancelled: the job was deleted before it ended; nothing was changed (cancelled)");
  assert.equal(errorText(failed("registration_cancelled", "the registration was cancelled; nothing was changed")),
    "Cancelled: the job was stopped before it ended; nothing was changed (registration_cancelled)");
  assert.equal(errorText(failed("something_new", "m")), "The registration failed: m (something_new)");
  assert.equal(errorText({ state: "failed", message: "", error: null }), "The registration failed: no reason given");
  const refused = Object.assign(new Error("this token may not import into case x"), { status: 403, code: "case_forbidden" });
  assert.equal(errorText(refused), `The registration failed: ${ERROR_WORDS.role_forbidden}: this token may not import into case x (case_forbidden)`);
  const missing = Object.assign(new Error("volume v has no registration to undo"), { status: 404, code: "not_registered" });
  assert.equal(errorText(missing, "Undoing failed"), "Undoing failed: that volume has no registration to undo: volume v has no registration to undo (not_registered)");
});

test("every error code the case service's registration code raises has words", () => {
  const src = join(dirname(fileURLToPath(import.meta.url)), "..", "..", "case-service", "src", "case_service");
  const files = [join(src, "registering.py"), join(src, "routers", "registration.py"),
    ...readdirSync(join(src, "registration")).filter((f) => f.endsWith(".py")).map((f) => join(src, "registration", f))];
  const codes = new Set();
  for (const f of files) {
    for (const m of readFileSync(f, "utf8").matchAll(/\b(?:[A-Z]\w*(?:Error|Refused|Parameter|Found|Conflict|Request))\(\s*"([a-z_]+)"/g)) codes.add(m[1]);
  }
  assert.ok(codes.has("same_volume") && codes.has("not_registered"), [...codes]);
  assert.deepEqual([...codes].filter((c) => !(c in ERROR_WORDS)), []);
});

test("the default pair: a CT onto an MR, else the newest onto the first", () => {
  const ct2 = { ...CT, id: "d".repeat(16), registration: undefined };
  assert.deepEqual(defaultPair([MR, CT]), { moving: CT.id, fixed: MR.id });
  assert.deepEqual(defaultPair([CT, MR, ct2]), { moving: ct2.id, fixed: MR.id }, "an unregistered CT first");
  const mr2 = { ...MR, id: "e".repeat(16) };
  assert.deepEqual(defaultPair([MR, mr2]), { moving: mr2.id, fixed: MR.id });
  assert.deepEqual(defaultPair([MR]), { moving: null, fixed: null });
  assert.deepEqual(defaultPair([CT, ct2]), { moving: ct2.id, fixed: CT.id });
});

test("the overlay slider drives the layer drawn over the other", () => {
  const layers = [{ index: 0, volume_id: MR.id }, { index: 1, volume_id: "f".repeat(16) }, { index: 2, volume_id: CT.id }];
  assert.equal(overlayIndex(layers, CT.id, MR.id), 2);
  assert.equal(overlayIndex(layers, MR.id, CT.id), 2, "an MR moved onto the CT: the CT is still the one on top");
  assert.equal(overlayIndex(layers, "0".repeat(16), MR.id), 0);
  assert.equal(overlayIndex([], CT.id, MR.id), null);
});

test("registered volumes say onto what; the pickers too", () => {
  assert.deepEqual(registeredNotes([MR, CT]), [{ id: CT.id, text: "Post-implant CT registered onto T1 MPRAGE" }]);
  assert.deepEqual(registeredNotes([CT]), [{ id: CT.id, text: `Post-implant CT registered onto volume ${MR.id}` }]);
  assert.deepEqual(registeredNotes([MR]), []);
  assert.equal(optionLabel(CT, [MR, CT]), "Post-implant CT · CT (registered onto T1 MPRAGE)");
  assert.equal(optionLabel(MR, [MR, CT]), "T1 MPRAGE · MR");
});
