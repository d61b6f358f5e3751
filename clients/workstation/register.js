// The workstation's "Register…" panel: bring one volume of the case (the moving one, by default the post-implant
// CT) onto another (the fixed one, by default the MR) with a rigid registration job on the case service, follow its
// progress (cancel deletes the job), then inspect the overlay (the moving CT's layer over the MR at the opacity set
// here, through the page's layer control) and accept the result or undo it. A registered volume shows what it is
// registered onto, with an Undo. Importing has no side effect: the page builds the panel (`new RegisterPanel(...)`)
// and the pure helpers below are tested on their own.
import { followJob, progressText } from "./pacs.js";

const $ = (id) => document.getElementById(id);
const MINUS = "\u2212";
const NO_ROTATION_DEG = 0.05; // below this a rotation is reported as none (its axis means nothing)

// What each failure of a registration means, for people (the service's message follows in the details).
export const ERROR_WORDS = {
  no_overlap: "the two volumes hardly overlap after registering (different parts of the body, or too far apart to start)",
  registration_failed: "no alignment was found",
  cancelled: "the job was deleted before it ended; nothing was changed",
  registration_cancelled: "the job was stopped before it ended; nothing was changed",
  interrupted: "the case service stopped while it ran; start it again",
  same_volume: "the moving and the fixed volume are the same",
  registration_cycle: "the fixed volume is itself registered onto the moving one: undo that first",
  not_registered: "that volume has no registration to undo",
  role_forbidden: "registering needs an admin token or an importer token of this case",
  unreachable: "the service could not be reached",
};

const signed = (v, digits) => `${v < 0 ? MINUS : "+"}${Math.abs(v).toFixed(digits)}`;
const norm = (v) => Math.hypot(...v);

/** A rigid 4×4 (row-major) as a rotation angle (degrees) about a unit axis and a translation (mm). */
export function rigidParts(matrix) {
  const R = matrix.slice(0, 3).map((row) => row.slice(0, 3));
  const translationMm = matrix.slice(0, 3).map((row) => row[3]);
  const cos = Math.max(-1, Math.min(1, (R[0][0] + R[1][1] + R[2][2] - 1) / 2));
  const angle = Math.acos(cos);
  let axis = [R[2][1] - R[1][2], R[0][2] - R[2][0], R[1][0] - R[0][1]];
  if (norm(axis) < 1e-6 && angle > Math.PI / 2) { // a half turn: the axis from the largest column of (R + I) / 2
    const cols = [0, 1, 2].map((j) => [0, 1, 2].map((i) => (R[i][j] + (i === j ? 1 : 0)) / 2));
    axis = cols.reduce((best, c) => (norm(c) > norm(best) ? c : best));
  }
  const length = norm(axis);
  return {
    angleDeg: (angle * 180) / Math.PI,
    axis: length > 1e-12 ? axis.map((v) => v / length) : [0, 0, 1],
    translationMm,
    distanceMm: norm(translationMm),
  };
}

const AXIS_NAMES = ["left–right", "posterior–anterior", "inferior–superior"];
const TOWARDS = [["left", "right"], ["posterior", "anterior"], ["inferior", "superior"]];

/** A rotation axis for people: the anatomical axis it is close to (within about 25°), or its RAS components. */
export function axisWords(axis) {
  const big = axis.findIndex((v) => Math.abs(v) >= 0.9);
  const parts = `R ${signed(axis[0], 2)}, A ${signed(axis[1], 2)}, S ${signed(axis[2], 2)}`;
  return big >= 0 ? `about the ${AXIS_NAMES[big]} axis (${parts})` : `about the axis (${parts})`;
}

/** A displacement for people, e.g. "6.0 mm right, 4.0 mm posterior, 5.0 mm superior" (parts under 0.05 mm left out). */
export function shiftWords(mm) {
  const parts = mm.map((v, i) => (Math.abs(v) < 0.05 ? null : `${Math.abs(v).toFixed(1)} mm ${TOWARDS[i][v > 0 ? 1 : 0]}`));
  return parts.filter(Boolean).join(", ") || "none";
}

/** The world centre of a volume record's grid in its import's geometry (where the moving volume started). */
export function importCentre(volume) {
  const A = volume.affine_original ?? volume.affine;
  const v = [...volume.shape.map((n) => (n - 1) / 2), 1];
  return A.slice(0, 3).map((row) => row.reduce((s, a, j) => s + a * v[j], 0));
}

/** The found transform in one sentence: its rotation, its translation and, given a centre, how far that moved. */
export function transformSentence(matrix, centre = null) {
  const { angleDeg, axis, translationMm, distanceMm } = rigidParts(matrix);
  const turn = angleDeg < NO_ROTATION_DEG ? "Not rotated" : `Rotated ${angleDeg.toFixed(1)}° ${axisWords(axis)}`;
  const shift = distanceMm < 0.05 ? "not translated" : `translated ${distanceMm.toFixed(1)} mm (${shiftWords(translationMm)})`;
  let moved = "";
  if (centre) {
    const to = matrix.slice(0, 3).map((row) => row[0] * centre[0] + row[1] * centre[1] + row[2] * centre[2] + row[3]);
    moved = `; its centre moved ${norm(to.map((v, i) => v - centre[i])).toFixed(1)} mm`;
  }
  return `${turn} and ${shift}${moved}.`;
}

/** A done registration for people: a headline, the transform, the measures, and the engine's warnings. */
export function resultSummary(volume, fixedLabel) {
  const r = volume.registration;
  const headline = `${volume.label} registered onto ${fixedLabel} in ${r.seconds.toFixed(1)} s.`;
  const measures = `Mattes mutual information ${signed(r.metric, 3).replace("+", "")} (lower is better) · overlap `
    + `${Math.round(r.overlap * 100)}% · ${r.iterations} iterations`;
  return { headline, transform: transformSentence(r.matrix, importCentre(volume)), measures, warnings: [...(r.warnings ?? [])] };
}

const CANCELLED = ["cancelled", "registration_cancelled"];

/** The job as one line under the progress bar: its message and the percentage done (or where it was cancelled). */
export function jobLine(job) {
  const line = progressText(job);
  return CANCELLED.includes(job.error?.code) ? line.replace(/^Failed at/, "Cancelled at") : line;
}

/** A failed job (its error) or a refused call (an ApiError) in words, with the service's code. */
export function errorText(failure, doing = "The registration failed") {
  const e = failure.error ?? failure;
  const code = e.code ?? null;
  const words = ERROR_WORDS[code] ?? (failure.status === 403 ? ERROR_WORDS.role_forbidden : null);
  const message = e.message || failure.message || "";
  if (CANCELLED.includes(code)) return `Cancelled: ${words} (${code})`;
  const detail = words && message && !message.startsWith(words) ? `${words}: ${message}` : words || message || "no reason given";
  return `${doing}: ${detail}${code ? ` (${code})` : ""}`;
}

/** The volumes' default roles: a CT moves onto an MR; otherwise the newest volume onto the first. */
export function defaultPair(volumes) {
  if (volumes.length < 2) return { moving: null, fixed: null };
  const ct = volumes.find((v) => v.modality === "CT" && !v.registration) ?? volumes.find((v) => v.modality === "CT");
  const moving = ct ?? volumes[volumes.length - 1];
  const fixed = volumes.find((v) => v.modality === "MR" && v.id !== moving.id) ?? volumes.find((v) => v.id !== moving.id);
  return { moving: moving.id, fixed: fixed.id };
}

/** The layer index the overlay slider drives: of the two volumes, the one drawn over the other (the higher layer). */
export function overlayIndex(layers, movingId, fixedId) {
  const found = layers.filter((l) => l.volume_id === movingId || l.volume_id === fixedId).map((l) => l.index);
  return found.length ? Math.max(...found) : null;
}

/** One line per registered volume of the case: "CT registered onto MR". */
export function registeredNotes(volumes) {
  const label = (id) => volumes.find((v) => v.id === id)?.label ?? `volume ${id}`;
  return volumes.filter((v) => v.registration)
    .map((v) => ({ id: v.id, text: `${v.label} registered onto ${label(v.registration.fixed_volume_id)}` }));
}

/** A volume as an option of the moving and fixed pickers. */
export function optionLabel(volume, volumes) {
  const onto = volume.registration ? volumes.find((v) => v.id === volume.registration.fixed_volume_id)?.label : null;
  return `${volume.label} · ${volume.modality}${volume.registration ? ` (registered onto ${onto ?? "another volume"})` : ""}`;
}

const node = (tag, props = {}, ...children) => {
  const el = Object.assign(document.createElement(tag), props);
  el.append(...children);
  return el;
};
const path = (caseId, volumeId) => `/api/v1/cases/${encodeURIComponent(caseId)}/volumes/${encodeURIComponent(volumeId)}/registration`;

export class RegisterPanel {
  /** actions: api() → the signed-in Api; currentCase() → the open case record or null; reload(caseId);
   * setLayer(index, fields) → the page's layer control. */
  constructor(actions) {
    this.actions = actions;
    this.running = null; // { caseId, jobId } while a job runs
    this.result = null; // { caseId, volume, fixedLabel } from done until accepted or undone
    this.sliding = false;
    $("register-button").onclick = () => this.open();
    $("register-close").onclick = () => this.close();
    $("register-start").onclick = () => this.start();
    $("register-cancel").onclick = () => this.cancel();
    $("register-accept").onclick = () => this.accept();
    $("register-undo").onclick = () => this.result && this.undo(this.result.caseId, this.result.volume.id);
    $("register-moving").onchange = () => this.refresh();
    $("register-fixed").onchange = () => this.refresh();
    const slider = $("register-opacity");
    slider.oninput = () => this.overlay({ opacity: Number(slider.value) });
    slider.onpointerdown = () => { this.sliding = true; };
    slider.onpointerup = slider.onpointercancel = () => { this.sliding = false; };
  }

  volumes() {
    return this.actions.currentCase()?.volumes ?? [];
  }

  /** A case was (re)opened: the pickers, the notes of registered volumes, and the result if it is this case's. */
  show(ui) {
    this.ui = ui;
    const volumes = this.volumes();
    const caseId = this.actions.currentCase()?.id;
    if (this.result && this.result.caseId !== caseId) this.result = null;
    const keep = this.shownCase === caseId ? { moving: $("register-moving").value, fixed: $("register-fixed").value } : {};
    this.shownCase = caseId;
    const pair = defaultPair(volumes);
    for (const role of ["moving", "fixed"]) {
      const select = $(`register-${role}`);
      select.replaceChildren(...volumes.map((v) => new Option(optionLabel(v, volumes), v.id)));
      select.value = keep[role] ?? "";
      if (!select.value) select.value = pair[role] ?? "";
    }
    this.render();
  }

  /** A line per registered volume with its Undo; the one whose result waits for Accept or Undo is in the panel. */
  notes() {
    const caseId = this.actions.currentCase()?.id;
    const pending = !$("register").hidden && this.result?.volume.id;
    $("registered").replaceChildren(...registeredNotes(this.volumes()).filter((n) => n.id !== pending).map((n) => {
      const undo = node("button", { type: "button", className: "register-undo-note", textContent: "Undo",
        title: "Back to the geometry of the import" });
      undo.onclick = () => this.undo(caseId, n.id);
      return node("div", { className: "registered-note" }, node("span", { textContent: n.text }), undo);
    }));
  }

  open() {
    $("register").hidden = false;
    this.render();
    $("register").scrollIntoView({ block: "nearest" });
    (this.running ? $("register-cancel") : $("register-moving")).focus();
  }

  close() {
    $("register").hidden = true;
    this.notes();
    $("register-button").focus();
  }

  /** Enable what can be done now and say why not otherwise. */
  refresh() {
    const volumes = this.volumes();
    const [moving, fixed] = [$("register-moving").value, $("register-fixed").value];
    const why = !this.actions.currentCase() ? "Open a case first."
      : volumes.length < 2 ? "This case has one volume: import a second one (e.g. the CT) to register it."
        : moving === fixed ? "Choose two different volumes." : "";
    $("register-why").textContent = this.running ? "" : why;
    $("register-start").disabled = Boolean(this.running || why);
    $("register-moving").disabled = $("register-fixed").disabled = Boolean(this.running);
    $("register-button").disabled = volumes.length < 2 && !this.running && !this.result;
    const percent = this.running ? ` · ${$("register-progress").value}%` : "";
    $("register-button").textContent = `Register…${percent}`;
  }

  render() {
    $("register-job").hidden = !this.running && $("register-job").dataset.state !== "failed";
    $("register-cancel").hidden = !this.running;
    $("register-result").hidden = !this.result;
    $("register-form").hidden = Boolean(this.result);
    if (this.result) this.showResult();
    this.notes();
    this.refresh();
  }

  async start() {
    const target = this.actions.currentCase();
    const [moving, fixed] = [$("register-moving").value, $("register-fixed").value];
    if (this.running || !target || !moving || !fixed || moving === fixed) return;
    this.running = { caseId: target.id, jobId: null };
    this.result = null;
    this.showError(null);
    this.showJob({ state: "queued", progress: 0, message: "asking the case service to register" });
    this.render();
    $("register-cancel").disabled = true;
    $("register-cancel").focus();
    const fixedLabel = this.volumes().find((v) => v.id === fixed)?.label ?? fixed;
    try {
      const api = this.actions.api();
      const { job_id: jobId } = await api.call("POST", path(target.id, moving), { fixed_volume_id: fixed, method: "rigid" });
      this.running.jobId = jobId;
      $("register-cancel").disabled = false;
      const job = await followJob(api, jobId, (j) => this.showJob(j));
      this.showJob(job);
      if (job.state === "done") {
        this.result = { caseId: target.id, volume: job.result, fixedLabel, reveal: true };
        if (this.actions.currentCase()?.id === target.id) await this.actions.reload(target.id);
      } else {
        this.showError(errorText(job));
      }
    } catch (exc) {
      this.showJob({ state: "failed", progress: Number($("register-progress").value) / 100, message: "" });
      this.showError(errorText(exc));
    } finally {
      this.running = null;
      this.render();
    }
    if (this.result && !$("register").hidden) $("register-accept").scrollIntoView({ block: "center" }); // room for rows still filling in
  }

  async cancel() {
    if (!this.running?.jobId) return;
    $("register-cancel").disabled = true;
    $("register-progress-text").textContent = "Cancelling…";
    try {
      await this.actions.api().call("DELETE", `/api/v1/jobs/${encodeURIComponent(this.running.jobId)}`);
    } catch (exc) {
      this.showError(errorText(exc, "Cancelling failed"));
      $("register-cancel").disabled = false;
    }
  }

  accept() {
    this.result = null;
    $("register-job").dataset.state = "";
    this.render();
    this.close();
  }

  /** DELETE the volume's registration, then reopen the case at the import's geometry. */
  async undo(caseId, volumeId) {
    const label = this.volumes().find((v) => v.id === volumeId)?.label ?? volumeId;
    for (const b of document.querySelectorAll("#register-undo, .register-undo-note")) b.disabled = true;
    try {
      await this.actions.api().call("DELETE", path(caseId, volumeId));
      if (this.result?.volume.id === volumeId) this.result = null;
      $("register-job").dataset.state = "";
      this.showError(null);
      $("register-note").textContent = `Undone: ${label} is back at the geometry of its import.`;
      if (this.actions.currentCase()?.id === caseId) await this.actions.reload(caseId);
    } catch (exc) {
      this.showError(errorText(exc, "Undoing failed"));
    } finally {
      for (const b of document.querySelectorAll("#register-undo, .register-undo-note")) b.disabled = false;
      this.render();
    }
  }

  showJob(job) {
    const section = $("register-job");
    section.hidden = false;
    section.dataset.state = job.state;
    const bar = $("register-progress");
    bar.value = job.state === "done" ? 100 : Math.floor(Math.max(0, Math.min(1, job.progress ?? 0)) * 100);
    bar.setAttribute("aria-valuetext", jobLine(job));
    $("register-progress-text").textContent = jobLine(job);
    $("register-note").textContent = "";
    this.refresh();
  }

  showError(text) {
    $("register-error").textContent = text ?? "";
    $("register-error").hidden = !text;
  }

  showResult() {
    const { volume, fixedLabel } = this.result;
    const s = resultSummary(volume, fixedLabel);
    $("register-headline").textContent = s.headline;
    $("register-transform").textContent = s.transform;
    $("register-measures").textContent = s.measures;
    $("register-warnings").replaceChildren(...s.warnings.map((w) => node("li", { textContent: w })));
    const index = this.overlayLayer();
    const top = index === null || this.ui.layers[index].volume_id === volume.id;
    $("register-opacity-label").textContent = top ? `${volume.label} over ${fixedLabel}` : `${fixedLabel} over ${volume.label}`;
  }

  /** The overlay's layer: the registered volume's or the fixed one's, whichever is drawn over the other. */
  overlayLayer() {
    if (!this.result || !this.ui) return null;
    return overlayIndex(this.ui.layers, this.result.volume.id, this.result.volume.registration.fixed_volume_id);
  }

  overlay(fields) {
    const index = this.overlayLayer();
    if (index !== null) this.actions.setLayer(index, fields);
  }

  /** The session's state arrived: the slider follows the overlay layer's opacity; a fresh result shows its layer. */
  sync(ui) {
    this.ui = ui;
    const index = this.overlayLayer();
    if (index === null || !ui.local) return;
    const style = ui.local.layers?.[String(index)] ?? {};
    if (this.result.reveal && this.actions.currentCase()?.id === this.result.caseId) {
      this.result.reveal = false;
      if (style.visible === false) this.overlay({ visible: true });
    }
    if (!this.sliding) $("register-opacity").value = style.opacity ?? ui.layers[index]?.opacity ?? 0.7;
    this.showResult();
  }
}
