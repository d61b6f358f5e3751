// The workstation's "Import from PACS" dialog: search the hospital PACS, retrieve a study (or the series chosen)
// into the open case as a job, follow the job's progress, then show what was imported and what was skipped and why.
// The search answer identifies patients: it lives in this dialog's DOM only while the dialog is open (closing clears
// it), and is never kept in storage or written to the console. Importing has no side effect: the page builds the
// dialog (`new PacsPanel(...)`) and the pure helpers below are tested on their own.

const $ = (id) => document.getElementById(id);
export const POLL_MS = 500;
const POLL_RETRIES = 10; // a lost connection while following a job: tried again this many times before giving up

// What each skip reason of the importer means, for people (the message says which series and why).
export const SKIP_REASONS = {
  not_dicom: "not a DICOM file",
  dicomdir: "DICOMDIR index (not needed)",
  non_image: "not an image (report, dose, RT, …)",
  localizer: "localizer / scout",
  secondary_capture: "secondary capture or screenshot",
  burned_in_annotation: "burned-in patient annotation",
  colour_image: "colour image",
  missing_slices: "slices missing",
  duplicate_positions: "two slices at one position",
  inconsistent_series: "slices do not stack",
  truncated: "file cut short",
  undecodable: "compression not readable",
  already_imported: "already in this case",
  too_large: "too large",
  unsupported: "not supported",
};

const plural = (n, one, many = `${one}s`) => `${n} ${n === 1 ? one : many}`;

/** A DICOM person name (Family^Given^Middle^Prefix^Suffix) as people write it: "Family, Given Middle". */
export function personName(name) {
  if (!name) return "";
  const [family = "", given = "", middle = ""] = String(name).split("=")[0].split("^");
  const first = [given, middle].filter(Boolean).join(" ");
  return [family, first].filter(Boolean).join(", ");
}

/** The two lines of a study in the result list: what it is, and whose. */
export function studyLines(study) {
  const what = [study.study_date ?? "date unknown", study.description || "no description",
    study.modalities?.length ? study.modalities.join(", ") : null, plural(study.series?.length ?? 0, "series", "series")];
  const who = [study.patient_name ? personName(study.patient_name) : null,
    study.patient_id ? `ID ${study.patient_id}` : null, study.accession_number ? `accession ${study.accession_number}` : null];
  return { title: what.filter(Boolean).join(" · "), detail: who.filter(Boolean).join(" · ") || "no patient details" };
}

/** One series as its checkbox label: "#2 CT · Axial · 6 images". */
export function seriesLabel(series) {
  const number = series.number !== null && series.number !== undefined ? `#${series.number}` : "#?";
  const images = series.images !== null && series.images !== undefined ? plural(series.images, "image") : "images: ?";
  return [`${number} ${series.modality ?? "?"}`, series.description || "no description", images].join(" · ");
}

/** What the retrieve button of a study says for the series ticked (`chosen` of `total`). */
export function retrieveLabel(chosen, total) {
  if (chosen === 0) return "Tick at least one series";
  return chosen === total ? `Retrieve the whole study (${plural(total, "series", "series")})` : `Retrieve ${chosen} of ${total} series`;
}

/** The retrieval request: the whole study, or the series named when only some are ticked. */
export function retrieveBody(study, chosenUids) {
  const all = study.series.map((s) => s.series_instance_uid);
  const chosen = all.filter((uid) => chosenUids.includes(uid));
  return chosen.length === all.length ? { study_instance_uid: study.study_instance_uid }
    : { study_instance_uid: study.study_instance_uid, series_instance_uids: chosen };
}

/** The search form's values as the query string, or { error } saying what to change. Dates: YYYY-MM-DD. */
export function searchQuery({ patientId = "", accession = "", from = "", to = "", modality = "" }) {
  const params = new URLSearchParams();
  const id = patientId.trim();
  const acc = accession.trim();
  if (id) params.set("patient_id", id);
  if (acc) params.set("accession_number", acc);
  const day = (d) => d.replaceAll("-", "");
  const [a, b] = [from.trim(), to.trim()];
  if (a && b && a > b) return { error: "The study date range ends before it starts." };
  if (a || b) params.set("study_date", a && b && a !== b ? `${day(a)}-${day(b)}` : day(a || b));
  if (modality) params.set("modality", modality);
  if (!params.size) return { error: "Fill in at least one field: patient ID, accession number, study date or modality." };
  if (id.length > 64 || acc.length > 16) return { error: "Patient ID has at most 64 characters, accession number 16." };
  return { query: params.toString() };
}

/** The job as one line under the progress bar: its message and the percentage done. */
export function progressText(job) {
  const percent = job.state === "done" ? 100 : Math.floor(Math.max(0, Math.min(1, job.progress ?? 0)) * 100);
  if (job.state === "failed") return `Failed at ${percent}%`;
  if (job.state === "done") return "Done · 100%";
  const message = job.message || (job.state === "queued" ? "waiting to start" : "working");
  return `${message[0].toUpperCase()}${message.slice(1)} · ${percent}%`;
}

/** A finished job's result for people: a headline, a line per volume imported, a line per group of files skipped. */
export function importSummary(result) {
  const volumes = result?.volumes ?? [];
  const skipped = result?.skipped ?? [];
  const files = skipped.reduce((n, s) => n + (s.files ?? 0), 0);
  const headline = volumes.length
    ? `Imported ${plural(volumes.length, "volume")}${skipped.length ? `; skipped ${plural(files, "file")} (reasons below)` : ""}.`
    : `Nothing was imported${skipped.length ? `: ${plural(files, "file")} skipped (reasons below)` : ""}.`;
  return {
    headline,
    volumes: volumes.map((v) => ({ text: [v.label, v.modality].filter(Boolean).join(" · "),
      warnings: (v.warnings ?? []).map((w) => w.message) })),
    skipped: skipped.map((s) => ({
      text: `${SKIP_REASONS[s.reason] ?? s.reason} (${plural(s.files ?? 0, "file")}): ${s.message}`,
      fix: s.fix ?? null,
    })),
  };
}

/** A failed job's error for people. */
export function jobError(job) {
  const e = job.error ?? {};
  const why = e.message || job.message || "the import failed";
  return `The import failed: ${why}${e.code ? ` (${e.code})` : ""}${e.fix ? `. Fix: ${e.fix}` : ""}`;
}

/** A search or retrieval refusal for people: the service's message, with a hint for the usual causes. */
export function refusalText(exc) {
  if (exc.status === 403) return `Not allowed: ${exc.message} (searching and importing need an admin or importer token).`;
  if (exc.code === "pacs_not_configured") return "No PACS is configured for this Stereotax (STEREOTAX_DICOMWEB_URL).";
  return exc.message;
}

const wait = (ms) => new Promise((ok) => setTimeout(ok, ms));

/**
 * Follow a job until it is done or failed: `onUpdate(job)` at each change. A lost connection (status 0, 502–504)
 * is tried again up to POLL_RETRIES times; any other refusal ends the following with that error thrown.
 */
export async function followJob(api, jobId, onUpdate, { sleep = wait, intervalMs = POLL_MS } = {}) {
  let misses = 0;
  let last = null;
  for (;;) {
    let job;
    try {
      job = await api.get(`/api/v1/jobs/${encodeURIComponent(jobId)}`);
      misses = 0;
    } catch (exc) {
      if (!(exc.status === 0 || (exc.status >= 502 && exc.status <= 504)) || ++misses > POLL_RETRIES) throw exc;
      await sleep(intervalMs * misses);
      continue;
    }
    if (!last || job.updated_at !== last.updated_at || job.state !== last.state) onUpdate(job);
    last = job;
    if (job.state === "done" || job.state === "failed") return job;
    await sleep(intervalMs);
  }
}

const node = (tag, props = {}, ...children) => {
  const el = Object.assign(document.createElement(tag), props);
  el.append(...children);
  return el;
};

export class PacsPanel {
  /** actions: api() → the signed-in Api; currentCase() → the open case record or null; reload(caseId). */
  constructor(actions) {
    this.actions = actions;
    this.running = false;
    this.root = $("pacs");
    $("pacs-button").onclick = () => this.open();
    $("pacs-close").onclick = () => this.close();
    $("pacs-form").onsubmit = (e) => { e.preventDefault(); this.search(); };
    $("pacs-to").onchange = () => { if (!$("pacs-from").value) $("pacs-from").value = $("pacs-to").value; };
    window.addEventListener("keydown", (e) => { // first, wherever the focus is: the dialog is modal
      if (this.root.hidden) return;
      e.stopPropagation(); // while it is open, keys drive none of the viewer's shortcuts
      if (e.key === "Escape") { e.preventDefault(); this.close(); }
    }, true);
    this.root.addEventListener("mousedown", (e) => { if (e.target === this.root) this.close(); });
  }

  open() {
    const c = this.actions.currentCase();
    $("pacs-target").textContent = c ? `Into case: ${c.label} (${c.id})` : "Open a case first: a study is imported into the open case.";
    this.root.hidden = false;
    this.refreshButtons();
    $("pacs-patient-id").focus();
  }

  /** Close: the search form and answer are cleared (nothing identifying stays on the page); a running job goes on. */
  close() {
    this.root.hidden = true;
    this.searchSeq = (this.searchSeq ?? 0) + 1; // an answer still on its way is dropped
    $("pacs-form").reset();
    $("pacs-results").replaceChildren();
    $("pacs-search-status").textContent = "";
    $("pacs-search").disabled = false;
    if (!this.running) $("pacs-job").hidden = true;
    $("pacs-button").focus();
  }

  async search() {
    const asked = searchQuery({ patientId: $("pacs-patient-id").value, accession: $("pacs-accession").value,
      from: $("pacs-from").value, to: $("pacs-to").value, modality: $("pacs-modality").value });
    const status = $("pacs-search-status");
    status.classList.remove("error");
    if (asked.error || !this.actions.api()) {
      status.classList.add("error");
      status.textContent = asked.error ?? "Sign in first.";
      return;
    }
    const seq = this.searchSeq = (this.searchSeq ?? 0) + 1;
    $("pacs-search").disabled = true;
    $("pacs-results").replaceChildren();
    status.textContent = "Searching the PACS…";
    try {
      const studies = await this.actions.api().get(`/api/v1/pacs/studies?${asked.query}`);
      if (seq !== this.searchSeq) return;
      status.textContent = studies.length ? `${plural(studies.length, "study", "studies")} found. Tick the series to import, then retrieve.`
        : "No study matches. Check the values (the PACS matches them exactly).";
      $("pacs-results").replaceChildren(...studies.map((s) => this.studyCard(s)));
      this.refreshButtons();
    } catch (exc) {
      if (seq !== this.searchSeq) return;
      status.classList.add("error");
      status.textContent = `The search failed: ${refusalText(exc)}`;
    } finally {
      if (seq === this.searchSeq) $("pacs-search").disabled = false;
    }
  }

  studyCard(study) {
    const { title, detail } = studyLines(study);
    const button = node("button", { type: "button", className: "pacs-retrieve" });
    const boxes = study.series.map((s) => node("input", { type: "checkbox", checked: true, value: s.series_instance_uid }));
    const list = node("ul", { className: "pacs-series" },
      ...study.series.map((s, i) => node("li", {}, node("label", {}, boxes[i], ` ${seriesLabel(s)}`))));
    const card = node("article", { className: "pacs-study" }, node("div", { className: "pacs-study-title", textContent: title }),
      node("div", { className: "muted", textContent: detail }), list, button);
    card.update = () => {
      const chosen = boxes.filter((b) => b.checked).length;
      button.textContent = retrieveLabel(chosen, boxes.length);
      button.disabled = this.running || chosen === 0 || !this.actions.currentCase();
      button.title = this.running ? "An import is running: wait until it ends"
        : this.actions.currentCase() ? "" : "Open a case first: the study is imported into the open case";
    };
    for (const b of boxes) b.onchange = card.update;
    button.onclick = () => this.retrieve(study, boxes.filter((b) => b.checked).map((b) => b.value));
    return card;
  }

  refreshButtons() {
    for (const card of $("pacs-results").children) card.update?.();
    const percent = this.running ? ` · ${$("pacs-progress").value}%` : "";
    $("pacs-button").textContent = `Import from PACS${percent}`;
  }

  async retrieve(study, chosenUids) {
    const target = this.actions.currentCase();
    if (this.running || !target) return;
    this.running = true;
    this.showJob({ state: "queued", progress: 0, message: "asking the case service to retrieve the study" });
    $("pacs-job").focus(); // the retrieve button is disabled now: the focus stays in the dialog, on the progress
    try {
      const body = retrieveBody(study, chosenUids);
      const { job_id: jobId } = await this.actions.api().call("POST", `/api/v1/cases/${encodeURIComponent(target.id)}/pacs`, body);
      const job = await followJob(this.actions.api(), jobId, (j) => this.showJob(j));
      this.showJob(job);
      if (job.state === "done" && this.actions.currentCase()?.id === target.id) await this.actions.reload(target.id);
    } catch (exc) {
      this.showJob({ state: "failed", progress: Number($("pacs-progress").value) / 100, message: "",
        error: { code: exc.code, message: refusalText(exc) } });
    } finally {
      this.running = false;
      this.refreshButtons();
    }
  }

  /** The job section: the progress bar and its line, then the summary (done) or the error (failed). */
  showJob(job) {
    $("pacs-job").hidden = false;
    $("pacs-job").dataset.state = job.state;
    const bar = $("pacs-progress");
    bar.value = job.state === "done" ? 100 : Math.floor((job.progress ?? 0) * 100);
    bar.setAttribute("aria-valuetext", progressText(job));
    $("pacs-progress-text").textContent = progressText(job);
    $("pacs-error").textContent = job.state === "failed" ? jobError(job) : "";
    $("pacs-error").hidden = job.state !== "failed";
    const summary = $("pacs-summary");
    summary.replaceChildren();
    if (job.state === "done") {
      const s = importSummary(job.result);
      summary.append(node("p", { className: "pacs-headline", textContent: s.headline }));
      const hints = (lines) => lines.map((t) => node("div", { className: "hint", textContent: t }));
      if (s.volumes.length) {
        summary.append(node("ul", { className: "pacs-volumes" },
          ...s.volumes.map((v) => node("li", { textContent: v.text }, ...hints(v.warnings.map((w) => `Warning: ${w}`))))));
      }
      if (s.skipped.length) {
        summary.append(node("p", { className: "muted", textContent: "Skipped:" }), node("ul", { className: "pacs-skipped" },
          ...s.skipped.map((k) => node("li", { textContent: k.text }, ...hints(k.fix ? [`Fix: ${k.fix}`] : [])))));
      }
    }
    this.refreshButtons();
  }
}
