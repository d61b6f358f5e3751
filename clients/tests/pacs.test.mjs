// The PACS import dialog's pure parts: study and series rows, the search query, the retrieval body, the progress
// line, the summary of a finished job, the error of a failed one, and following a job to its end.
import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { dirname, join } from "node:path";
import test from "node:test";
import { fileURLToPath } from "node:url";

import {
  followJob, importSummary, jobError, personName, progressText, refusalText, retrieveBody, retrieveLabel, searchQuery,
  seriesLabel, SKIP_REASONS, studyLines,
} from "../workstation/pacs.js";

const STUDY = {
  study_instance_uid: "1.2.3", patient_id: "P-001", patient_name: "DOE^JANE^M", accession_number: "A77",
  study_date: "2024-03-01", description: "Head routine", modalities: ["CT", "SR"],
  series: [
    { series_instance_uid: "1.2.3.1", modality: "CT", description: "Axial", number: 2, images: 6 },
    { series_instance_uid: "1.2.3.2", modality: "SR", description: null, number: null, images: 1 },
  ],
};

test("a person name reads Family, Given Middle", () => {
  assert.equal(personName("DOE^JANE^M"), "DOE, JANE M");
  assert.equal(personName("DOE"), "DOE");
  assert.equal(personName("^JANE"), "JANE");
  assert.equal(personName("Yamada^Tarou=山田^太郎"), "Yamada, Tarou"); // the alphabetic group only
  assert.equal(personName(null), "");
});

test("a study row says what, when and whose", () => {
  assert.deepEqual(studyLines(STUDY), {
    title: "2024-03-01 · Head routine · CT, SR · 2 series",
    detail: "DOE, JANE M · ID P-001 · accession A77",
  });
  const bare = { ...STUDY, patient_id: null, patient_name: null, accession_number: null, study_date: null,
    description: null, modalities: [], series: [STUDY.series[0]] };
  assert.deepEqual(studyLines(bare), { title: "date unknown · no description · 1 series", detail: "no patient details" });
});

test("a series row says number, modality, description and images", () => {
  assert.equal(seriesLabel(STUDY.series[0]), "#2 CT · Axial · 6 images");
  assert.equal(seriesLabel(STUDY.series[1]), "#? SR · no description · 1 image");
  assert.equal(seriesLabel({ modality: null, description: "", number: 0, images: null }), "#0 ? · no description · images: ?");
});

test("the retrieve button and body follow the series ticked", () => {
  assert.equal(retrieveLabel(2, 2), "Retrieve the whole study (2 series)");
  assert.equal(retrieveLabel(1, 2), "Retrieve 1 of 2 series");
  assert.equal(retrieveLabel(0, 2), "Tick at least one series");
  assert.deepEqual(retrieveBody(STUDY, ["1.2.3.2", "1.2.3.1"]), { study_instance_uid: "1.2.3" });
  assert.deepEqual(retrieveBody(STUDY, ["1.2.3.2", "9.9"]), { study_instance_uid: "1.2.3", series_instance_uids: ["1.2.3.2"] });
});

test("the search query: trimmed values, DICOM dates, at least one field", () => {
  assert.deepEqual(searchQuery({ patientId: "  P-001 " }), { query: "patient_id=P-001" });
  assert.deepEqual(searchQuery({ accession: "A77", modality: "CT" }), { query: "accession_number=A77&modality=CT" });
  assert.deepEqual(searchQuery({ from: "2024-03-01" }), { query: "study_date=20240301" });
  assert.deepEqual(searchQuery({ to: "2024-03-01" }), { query: "study_date=20240301" });
  assert.deepEqual(searchQuery({ from: "2024-03-01", to: "2024-03-01" }), { query: "study_date=20240301" });
  assert.deepEqual(searchQuery({ from: "2024-01-01", to: "2024-03-01" }), { query: "study_date=20240101-20240301" });
  assert.match(searchQuery({ from: "2024-03-02", to: "2024-03-01" }).error, /ends before it starts/);
  assert.match(searchQuery({ patientId: "   " }).error, /at least one field/);
  assert.match(searchQuery({ accession: "x".repeat(17) }).error, /16/);
  assert.deepEqual(searchQuery({ patientId: "a&b=c" }), { query: "patient_id=a%26b%3Dc" });
});

test("the progress line: the job's message and the percentage, never 100 before done", () => {
  assert.equal(progressText({ state: "queued", progress: 0, message: "" }), "Waiting to start · 0%");
  assert.equal(progressText({ state: "running", progress: 0.25, message: "retrieving from the PACS: 3 of 6 images" }),
    "Retrieving from the PACS: 3 of 6 images · 25%");
  assert.equal(progressText({ state: "running", progress: 0.999, message: "storing" }), "Storing · 99%");
  assert.equal(progressText({ state: "running", progress: 1.5, message: "x" }), "X · 100%");
  assert.equal(progressText({ state: "done", progress: 0.98, message: "done" }), "Done · 100%");
  assert.equal(progressText({ state: "failed", progress: 0.1, message: "" }), "Failed at 10%");
});

test("the summary: volumes imported, files skipped with the reason, the message and the fix", () => {
  const s = importSummary({
    volumes: [{ label: "Axial", modality: "CT", shape: [16, 16, 6], warnings: [{ code: "w", message: "resampled" }] }],
    skipped: [
      { reason: "localizer", message: "series 1 is a localizer", files: 1 },
      { reason: "colour_image", message: "series 4 is RGB", files: 20, fix: "export it as greyscale" },
      { reason: "something_new", message: "m", files: 0 },
    ],
  });
  assert.equal(s.headline, "Imported 1 volume; skipped 21 files (reasons below).");
  assert.deepEqual(s.volumes, [{ text: "Axial · CT", warnings: ["resampled"] }]);
  assert.deepEqual(s.skipped, [
    { text: "localizer / scout (1 file): series 1 is a localizer", fix: null },
    { text: "colour image (20 files): series 4 is RGB", fix: "export it as greyscale" },
    { text: "something_new (0 files): m", fix: null },
  ]);
  assert.equal(importSummary({ volumes: [{ label: "a", modality: "MR", shape: [1, 2, 3], warnings: [] }, { label: "b", modality: "MR" }], skipped: [] }).headline,
    "Imported 2 volumes.");
  assert.equal(importSummary({ volumes: [], skipped: [{ reason: "non_image", message: "SR", files: 3 }] }).headline,
    "Nothing was imported: 3 files skipped (reasons below).");
  assert.equal(importSummary(null).headline, "Nothing was imported.");
});

test("every skip reason of the importer (proto's SkipReason) has words", () => {
  const models = readFileSync(join(dirname(fileURLToPath(import.meta.url)), "..", "..", "proto", "src", "stereotax_proto", "models", "dicom.py"), "utf8");
  const literal = models.match(/^SkipReason = Literal\[([\s\S]*?)^\]/m)[1];
  const reasons = [...literal.matchAll(/^\s*"(\w+)",/gm)].map((m) => m[1]);
  assert.ok(reasons.length >= 15, reasons);
  assert.deepEqual(Object.keys(SKIP_REASONS).sort(), reasons.sort());
});

test("a failed job and a refusal say why", () => {
  assert.equal(jobError({ state: "failed", message: "failed", error: { code: "pacs_not_found", message: "no such study" } }),
    "The import failed: no such study (pacs_not_found)");
  assert.equal(jobError({ state: "failed", message: "interrupted", error: null }), "The import failed: interrupted");
  assert.equal(jobError({ state: "failed", error: { code: "c", message: "m", fix: "f" } }), "The import failed: m (c). Fix: f");
  assert.match(refusalText({ status: 403, code: "forbidden", message: "no" }), /admin or importer/);
  assert.match(refusalText({ status: 404, code: "pacs_not_configured", message: "x" }), /No PACS is configured/);
  assert.equal(refusalText({ status: 502, code: "pacs_unreachable", message: "the PACS did not answer" }), "the PACS did not answer");
});

/** An Api stand-in answering the job route from a script: a job, or an error to throw. */
function scripted(answers) {
  const asked = [];
  return { asked, get: async (path) => { asked.push(path); const a = answers.shift(); if (a instanceof Error) throw a; return a; } };
}
const job = (state, progress, updated) => ({ id: "ab", state, progress, message: state, updated_at: updated });
const apiError = (status) => Object.assign(new Error(`HTTP ${status}`), { status, code: "x" });

test("following a job reports each change once and ends at done or failed", async () => {
  const api = scripted([job("queued", 0, 1), job("queued", 0, 1), job("running", 0.5, 2), apiError(0), apiError(503), job("done", 1, 3)]);
  const seen = [];
  const sleeps = [];
  const last = await followJob(api, "ab/../x", (j) => seen.push([j.state, j.progress]), { sleep: async (ms) => sleeps.push(ms), intervalMs: 10 });
  assert.equal(last.state, "done");
  assert.deepEqual(seen, [["queued", 0], ["running", 0.5], ["done", 1]]);
  assert.equal(api.asked[0], "/api/v1/jobs/ab%2F..%2Fx");
  assert.deepEqual(sleeps, [10, 10, 10, 10, 20]); // a lost connection waits longer each time
  const failed = await followJob(scripted([job("failed", 0.2, 1)]), "ab", () => {}, { sleep: async () => {} });
  assert.equal(failed.state, "failed");
});

test("following a job stops at a refusal, or after too many lost connections", async () => {
  await assert.rejects(followJob(scripted([job("running", 0, 1), apiError(404)]), "ab", () => {}, { sleep: async () => {} }),
    (e) => e.status === 404);
  await assert.rejects(followJob(scripted(Array.from({ length: 11 }, () => apiError(0))), "ab", () => {}, { sleep: async () => {} }),
    (e) => e.status === 0);
});
