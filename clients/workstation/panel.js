// The workstation's side panel: conventions, layers (visibility, opacity, presets, the layer a window drag
// changes), the 3D mode, quality and crop box, and the electrode list grouped by shaft.
import { shafts } from "../shared/geometry.js";

const $ = (id) => document.getElementById(id);
const PRESET_NAMES = { "ct-brain": "CT brain", "ct-subdural": "CT subdural", "ct-bone": "CT bone", "mr-auto": "MR auto" };
const AXES = ["x", "y", "z"];

export class Panel {
  constructor(actions) {
    this.actions = actions;
    this.activeLayer = 0;
    this.contacts = [];
    for (const input of document.querySelectorAll("input[name=convention]")) {
      input.onchange = () => this.setConvention(input.value);
    }
    $("mode").onchange = (e) => this.setMode(e.target.value);
    $("quality").onchange = (e) => actions.control({ op: "render", quality: e.target.value });
    $("planes").onchange = (e) => actions.control({ op: "render", planes: e.target.checked });
    $("peel").oninput = (e) => { $("peel-mm").textContent = `${e.target.value} mm`; };
    $("peel").onchange = (e) => actions.control({ op: "render", peel_mm: Number(e.target.value) });
    $("ct-look").onchange = (e) => actions.control({ op: "render", ct_look: e.target.value });
    $("crop-on").onchange = () => this.sendCrop();
    $("electrode-search").oninput = (e) => this.filter(e.target.value);
  }

  setConvention(value) {
    if (!this.ui?.local) return;
    this.ui.local.convention = value;
    for (const input of document.querySelectorAll("input[name=convention]")) input.checked = input.value === value;
    this.actions.control({ op: "convention", value });
  }

  setMode(mode) {
    if (!this.ui?.local) return;
    this.ui.local.mode = mode;
    $("mode").value = mode;
    this.actions.control({ op: "render", mode }, "rendermode");
  }

  /** A case was opened: build the layer rows, the crop sliders and the electrode list. */
  show(ui) {
    this.ui = ui;
    this.activeLayer = 0;
    const box = $("layers");
    box.innerHTML = "";
    for (const layer of ui.layers) {
      const row = document.createElement("div");
      row.className = "layer";
      row.dataset.index = layer.index;
      const presets = Object.keys(layer.presets ?? {});
      row.innerHTML = `
        <div class="row">
          <input type="radio" name="active-layer" title="window/level drags change this layer" ${layer.index === 0 ? "checked" : ""}>
          <label><input type="checkbox" class="visible" checked> ${escapeHtml(layer.label)}</label>
          <span class="muted">${escapeHtml(layer.modality)}</span>
        </div>
        <div class="row">
          <label>Opacity <input type="range" class="opacity" min="0" max="1" step="0.05" value="${layer.opacity}"></label>
          ${presets.length ? `<select class="preset" aria-label="preset"><option value="">preset…</option>${presets.map((p) => `<option value="${p}">${PRESET_NAMES[p] ?? p}</option>`).join("")}</select>` : ""}
        </div>
        <div class="row muted window"></div>`;
      row.querySelector("input[type=radio]").onchange = () => { this.activeLayer = layer.index; this.markActive(); };
      row.querySelector(".visible").onchange = (e) => this.actions.setLayer(layer.index, { visible: e.target.checked });
      row.querySelector(".opacity").oninput = (e) => this.actions.setLayer(layer.index, { opacity: Number(e.target.value) });
      const preset = row.querySelector(".preset");
      if (preset) preset.onchange = (e) => e.target.value && this.actions.setLayer(layer.index, { preset: e.target.value });
      box.append(row);
    }
    this.markActive();
    this.buildCrop(ui.extent);
    this.buildElectrodes(ui.caseRecord);
  }

  markActive() {
    for (const row of document.querySelectorAll(".layer")) row.classList.toggle("active", Number(row.dataset.index) === this.activeLayer);
  }

  /** The session's state arrived: show it. */
  sync(ui) {
    const L = ui.local;
    if (!L) return;
    $("mode").value = L.mode;
    $("quality").value = L.quality;
    $("planes").checked = L.planes;
    $("peel").value = L.peel_mm ?? 0;
    $("peel-mm").textContent = `${L.peel_mm ?? 0} mm`;
    $("ct-look").value = L.ct_look ?? "bone-metal";
    for (const input of document.querySelectorAll("input[name=convention]")) input.checked = input.value === L.convention;
    for (const row of document.querySelectorAll(".layer")) {
      const index = Number(row.dataset.index);
      const style = L.layers?.[String(index)] ?? {};
      row.querySelector(".visible").checked = style.visible ?? true;
      if (style.opacity !== undefined) row.querySelector(".opacity").value = style.opacity;
      const preset = row.querySelector(".preset");
      if (preset) preset.value = style.preset ?? "";
      const [c, w] = this.actions.layerWindow(index);
      row.querySelector(".window").textContent = `window ${fmt(w)} · level ${fmt(c)}${style.preset ? ` (${PRESET_NAMES[style.preset]})` : ""}`;
    }
    if (L.crop_mm && !ui.drag) {
      $("crop-on").checked = true;
      $("crop").hidden = false;
      this.cropInputs.forEach((input, i) => { input.value = L.crop_mm[i]; });
    } else if (!L.crop_mm) {
      $("crop-on").checked = false;
      $("crop").hidden = true;
    }
  }

  buildCrop([lo, hi]) {
    const box = $("crop");
    box.innerHTML = "";
    this.cropInputs = [];
    const inputs = [];
    for (let axis = 0; axis < 3; axis++) {
      const label = document.createElement("label");
      label.innerHTML = `<span>${AXES[axis]}</span>`;
      for (const end of [0, 1]) {
        const input = document.createElement("input");
        Object.assign(input, { type: "range", min: lo[axis], max: hi[axis], step: 0.5, value: end ? hi[axis] : lo[axis] });
        input.setAttribute("aria-label", `crop ${AXES[axis]} ${end ? "max" : "min"}`);
        input.oninput = () => this.sendCrop();
        label.append(input);
        inputs[axis + 3 * end] = input;
      }
      box.append(label);
    }
    this.cropInputs = inputs;
  }

  sendCrop() {
    if (!this.ui?.local) return;
    const on = $("crop-on").checked;
    $("crop").hidden = !on;
    if (!on) return this.actions.control({ op: "crop", box_mm: null });
    const v = this.cropInputs.map((input) => Number(input.value));
    for (let a = 0; a < 3; a++) if (v[a + 3] - v[a] < 1) v[a + 3] = v[a] + 1; // a box keeps some depth
    this.ui.local.crop_mm = v;
    this.actions.control({ op: "crop", box_mm: v });
  }

  buildElectrodes(caseRecord) {
    const list = $("electrodes");
    list.innerHTML = "";
    const groups = shafts(caseRecord);
    this.groups = groups;
    this.contacts = groups.flatMap((g) => g.contacts).filter((c) => c.position_mm);
    if (!groups.length) {
      list.innerHTML = "<p class='muted'>no electrodes in this case</p>";
      return;
    }
    for (const { group, contacts } of groups) {
      const details = document.createElement("details");
      details.className = "shaft";
      details.open = groups.length <= 4;
      details.innerHTML = `<summary>${escapeHtml(group)} <span class="muted">${contacts.length}</span></summary><div class="contacts"></div>`;
      const box = details.querySelector(".contacts");
      for (const c of contacts) {
        const b = document.createElement("button");
        b.className = "contact";
        b.textContent = c.name;
        b.dataset.name = c.name.toLowerCase();
        b.dataset.group = group.toLowerCase();
        b.disabled = !c.position_mm;
        b.onmouseenter = () => { b.title = this.describe(c); };
        b.onclick = (e) => {
          this.actions.centreOn(c.position_mm);
          this.actions.selectContact(c, e.shiftKey);
        };
        box.append(b);
      }
      list.append(details);
    }
  }

  describe(contact) {
    const value = this.ui.timebar.valueOf(contact);
    const where = contact.position_mm.map((v) => v.toFixed(1)).join(", ");
    return `${contact.name} — shaft ${contact.group} — (${where}) mm${value !== null ? ` — ${this.ui.timebar.featureName()} ${value.toFixed(2)}` : ""}`;
  }

  markSelected(names) {
    for (const b of document.querySelectorAll(".contact")) b.classList.toggle("selected", names.has(b.textContent));
  }

  filter(text) {
    const q = text.trim().toLowerCase();
    for (const details of document.querySelectorAll(".shaft")) {
      let any = false;
      for (const b of details.querySelectorAll(".contact")) {
        const show = !q || b.dataset.name.includes(q) || b.dataset.group.includes(q);
        b.hidden = !show;
        any ||= show;
      }
      details.hidden = !any;
      if (q && any) details.open = true;
    }
  }
}

function fmt(v) {
  return Math.abs(v) >= 100 ? v.toFixed(0) : v.toPrecision(3);
}

export function escapeHtml(text) {
  return String(text).replace(/[&<>"']/g, (ch) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[ch]);
}
