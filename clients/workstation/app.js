// The workstation viewer: a case's 3D view and its axial, coronal and sagittal planes streamed from the render
// service, driven with the mouse and keyboard. It renders nothing of the study itself: it draws the video frames
// and labels them from the frame messages.
import { ApiError, askToken, forgetToken, openCatalogue } from "../shared/api.js";
import { caseExtent, centre, contactAt, contactAt3d, finestSpacing, orbitBasis, shaftLabels, sliceNormal, viewPixelToWorld } from "../shared/geometry.js";
import { barTitle, drawColourBar, loadScales } from "../shared/colourbar.js";
import { FOLLOWER_OPS, joinError, joinPresentation, takeJoinCode } from "../shared/presentation.js";
import { StreamClient } from "../shared/stream.js";
import { Panel } from "./panel.js";
import { PacsPanel } from "./pacs.js";
import { PresentPanel } from "./present.js";
import { RegisterPanel } from "./register.js";
import { TimeBar } from "./timebar.js";

const $ = (id) => document.getElementById(id);
const MODES = ["composite", "mip", "iso"];
const MAX_STREAM = [1920, 1080]; // the stream's size follows the window up to this
const MOVE_PX = 3; // a press that moves less is a click

const ui = {
  api: null, caseRecord: null, extent: null, spacing: 1, stream: null, session: null, layers: [],
  local: null, meta: null, maximise: "", layout: null, drag: null, hoverView: null, joined: null,
  displayed: [], controlLatency: [], poseLatency: [],
};
window.stereotax = ui; // for the browser tests and for support: the page's live state

function setStatus(state, message = "") {
  const el = $("status");
  el.className = `status ${state}`;
  el.textContent = { idle: "not connected", loading: "loading case…", connecting: "connecting…", streaming: "streaming",
    reconnecting: "reconnecting…", failed: "stopped", ended: "presentation ended" }[state] ?? state;
  el.title = message;
  const banner = $("banner");
  banner.hidden = !(state === "reconnecting" || state === "failed" || state === "ended") || !message;
  banner.textContent = message;
}

// ---------------------------------------------------------------- start-up and the case picker

async function boot() {
  const code = takeJoinCode();
  if (code) return follow(code);
  const opened = await openCatalogue(boot, (message) => setStatus("failed", message));
  if (!opened) return;
  ui.api = opened.api;
  const cases = opened.cases;
  const picker = $("case-picker");
  picker.innerHTML = "";
  if (!cases.length) {
    picker.innerHTML = "<option value=''>no cases yet</option>";
    setStatus("idle", "No cases: import a study with the case service first.");
    return;
  }
  for (const c of cases) picker.add(new Option(`${c.label} (${c.id})`, c.id));
  const wanted = new URLSearchParams(location.search).get("case");
  picker.value = cases.some((c) => c.id === wanted) ? wanted : cases[0].id;
  picker.onchange = () => openCase(picker.value);
  await openCase(picker.value);
}

/** The stream's size: the stage's, up to MAX_STREAM, each of the 2×2 views an even size. */
function stageSize() {
  const stage = $("stage");
  const even4 = (v) => Math.max(64, Math.floor(v / 4) * 4);
  return [even4(Math.min(stage.clientWidth, MAX_STREAM[0])), even4(Math.min(stage.clientHeight, MAX_STREAM[1]))];
}

/** A presentation's follower: joined with the code alone; the presenter drives, this page looks on. */
async function follow(code) {
  setStatus("connecting", "joining the presentation…");
  const [width, height] = stageSize();
  try {
    ui.joined = await joinPresentation(code, "workstation", width, height);
  } catch (exc) {
    return setStatus("failed", joinError(exc));
  }
  ui.api = ui.joined.api;
  document.body.classList.add("follower");
  $("following").hidden = false;
  $("present-button").hidden = true;
  $("pacs-button").hidden = true;
  const picker = $("case-picker");
  picker.innerHTML = "";
  picker.add(new Option("the presenter's case", ui.joined.caseId));
  picker.disabled = true;
  $("follow-button").onclick = () => ui.stream?.control({ op: "follow" });
  await openCase(ui.joined.caseId, ui.joined.session);
}

async function openCase(caseId, session = null) {
  if (ui.stream) await ui.stream.stop();
  ui.stream = null;
  setStatus("loading");
  const url = new URL(location.href);
  url.searchParams.set("case", caseId);
  history.replaceState(null, "", url);
  try {
    ui.caseRecord = await ui.api.get(`/api/v1/cases/${caseId}`);
  } catch (exc) {
    if (exc instanceof ApiError && exc.status === 401) {
      forgetToken();
      return askToken("The token was refused; sign in again.", boot);
    }
    return setStatus("failed", `The case could not be opened: ${exc.message}`);
  }
  $("case-label").textContent = ui.caseRecord.description ? ui.caseRecord.description.split("\n")[0] : "";
  ui.register.show(ui);
  if (!ui.caseRecord.volumes?.length) return setStatus("failed", "This case has no volumes yet: import a study (Import from PACS) to see it.");
  ui.extent = caseExtent(ui.caseRecord);
  ui.spacing = finestSpacing(ui.caseRecord);
  const [width, height] = session ? [session.width, session.height] : stageSize();
  const stream = new StreamClient(ui.api, { caseId, client: "workstation", width, height, video: $("video") });
  ui.stream = stream;
  stream.addEventListener("status", (e) => setStatus(e.detail.state, e.detail.message));
  stream.addEventListener("state", (e) => onState(e.detail));
  stream.addEventListener("error", (e) => flash(`Refused: ${e.detail.message}`));
  stream.addEventListener("frame", (e) => { if (!ui.meta) ui.meta = e.detail; });
  stream.addEventListener("displayed", (e) => onDisplayed(e.detail));
  try {
    ui.session = await stream.start(session);
  } catch (exc) {
    if (ui.stream === stream) setStatus("failed", `The stream could not start: ${exc.message}`);
    return;
  }
  if (ui.stream !== stream) return; // another case was picked meanwhile
  ui.layers = ui.session.layers ?? [];
  ui.panel.show(ui);
  ui.timebar.show(ui);
}

function flash(text) {
  const banner = $("banner");
  banner.hidden = false;
  banner.textContent = text;
  clearTimeout(flash.timer);
  flash.timer = setTimeout(() => { if (ui.stream?.state === "streaming") banner.hidden = true; }, 4000);
}

// The service's state messages are authoritative: the page keeps no copy of how a control changes the controls
// (a window replacing a preset, and so on). Only a drag in progress keeps the camera it is sending.
const CAMERA = ["azimuth_deg", "elevation_deg", "distance_scale", "pan_mm"];

function onState(message) {
  const camera = ui.drag && ui.local ? Object.fromEntries(CAMERA.map((k) => [k, ui.local[k]])) : null;
  ui.local = Object.assign(structuredClone(message.controls), camera);
  if (message.presentation?.role === "follower") $("follow-button").hidden = !message.presentation.free_camera;
  ui.maximise = message.controls.layout ?? "";
  $("maximise").value = ui.maximise;
  ui.panel.sync(ui);
  ui.timebar.sync(ui);
  ui.register.sync(ui);
}

function onDisplayed({ meta, displayedAt, controlLatencyMs }) {
  if (meta) ui.meta = meta;
  const now = performance.now();
  ui.displayed.push(now);
  while (ui.displayed.length && ui.displayed[0] < now - 1000) ui.displayed.shift();
  if (controlLatencyMs !== null) {
    ui.controlLatency.push(controlLatencyMs);
    if (ui.controlLatency.length > 30) ui.controlLatency.shift();
  }
  ui.lastDisplayedAt = displayedAt;
  draw();
  if (meta && meta.time_s !== undefined) ui.timebar.frameTime(meta.time_s);
}

export function median(values) {
  if (!values.length) return null;
  const s = [...values].sort((a, b) => a - b);
  return s[Math.floor(s.length / 2)];
}

setInterval(() => {
  const lat = median(ui.controlLatency);
  $("stats").textContent = ui.stream?.state === "streaming"
    ? `${ui.displayed.length} fps${lat !== null ? ` · ${Math.round(lat)} ms` : ""}` : "";
}, 500);

// ---------------------------------------------------------------- drawing the frames

function viewsOf(meta) {
  return meta?.views ?? [];
}

function draw() {
  const canvas = $("view");
  const video = $("video");
  const dpr = window.devicePixelRatio || 1;
  const cw = Math.round(canvas.clientWidth * dpr);
  const ch = Math.round(canvas.clientHeight * dpr);
  if (canvas.width !== cw || canvas.height !== ch) Object.assign(canvas, { width: cw, height: ch });
  const ctx = canvas.getContext("2d");
  ctx.fillStyle = "#000";
  ctx.fillRect(0, 0, cw, ch);
  if (!video.videoWidth) return;
  const views = viewsOf(ui.meta);
  const max = ui.maximise && views.find((v) => v.view === ui.maximise);
  const src = max ? { x: max.x, y: max.y, width: max.width, height: max.height }
    : { x: 0, y: 0, width: video.videoWidth, height: video.videoHeight };
  const scale = Math.min(cw / src.width, ch / src.height);
  const dst = { x: (cw - src.width * scale) / 2, y: (ch - src.height * scale) / 2, width: src.width * scale, height: src.height * scale };
  ctx.imageSmoothingEnabled = true;
  ctx.drawImage(video, src.x, src.y, src.width, src.height, dst.x, dst.y, dst.width, dst.height);
  ui.layout = { src, dst, scale, dpr };
  ctx.font = `${Math.round(12 * dpr)}px system-ui, sans-serif`;
  for (const v of views) {
    if (max && v !== max) continue;
    const x0 = dst.x + (v.x - src.x) * scale;
    const y0 = dst.y + (v.y - src.y) * scale;
    const w = v.width * scale;
    const h = v.height * scale;
    ctx.strokeStyle = "#2c333b";
    ctx.strokeRect(x0 + 0.5, y0 + 0.5, w - 1, h - 1);
    ctx.fillStyle = "#8d98a5";
    ctx.textAlign = "left";
    ctx.textBaseline = "top";
    ctx.fillText(v.view === "3d" ? `3D · ${ui.local?.mode ?? ""}` : v.view, x0 + 6 * dpr, y0 + 4 * dpr);
    if (v.eye_mm) drawShaftNames(ctx, v, x0, y0, scale, dpr);
    if (v.view === "3d") drawScale(ctx, x0, y0, w, h, dpr);
    const labels = v.edge_labels ?? {};
    ctx.fillStyle = "#ffd54f";
    const pad = 6 * dpr;
    ctx.textAlign = "center";
    if (labels.top) { ctx.textBaseline = "top"; ctx.fillText(labels.top, x0 + w / 2, y0 + pad); }
    if (labels.bottom) { ctx.textBaseline = "bottom"; ctx.fillText(labels.bottom, x0 + w / 2, y0 + h - pad); }
    ctx.textBaseline = "middle";
    if (labels.left) { ctx.textAlign = "left"; ctx.fillText(labels.left, x0 + pad, y0 + h / 2); }
    if (labels.right) { ctx.textAlign = "right"; ctx.fillText(labels.right, x0 + w - pad, y0 + h / 2); }
  }
}

let scales = null;
loadScales().then((s) => { scales = s; });

/** The contacts' colour bar (feature, unit, scale, time; the activity field's threshold on it) at the 3D view's
 * bottom right, while a time cursor is set on a case with a recording. */
function drawScale(ctx, x0, y0, w, h, dpr) {
  const t = ui.local?.time_s;
  if (!scales || t === null || t === undefined || !(ui.caseRecord?.ieeg ?? []).length) return;
  const box = { x: x0 + w - 64 * dpr, y: y0 + h - 108 * dpr, w: 10 * dpr, h: 90 * dpr };
  drawColourBar(ctx, scales, box, barTitle(ui.timebar.featureName(), scales), `t = ${t.toFixed(1)} s`, dpr);
}

/** Shaft names at each shaft's entry in the 3D view, drawn crisp over the video from the frame's eye geometry. */
function drawShaftNames(ctx, view, x0, y0, scale, dpr) {
  ctx.save();
  ctx.font = `600 ${Math.round(12 * dpr)}px system-ui, sans-serif`;
  ctx.textAlign = "left";
  ctx.textBaseline = "bottom";
  ctx.lineWidth = 3 * dpr;
  ctx.strokeStyle = "rgba(0, 0, 0, 0.85)";
  ctx.fillStyle = "#e8f1ff";
  for (const label of shaftLabels(view, ui.panel?.groups ?? [])) {
    const x = x0 + label.col * scale + 4 * dpr;
    const y = y0 + label.row * scale - 4 * dpr;
    ctx.strokeText(label.text, x, y);
    ctx.fillText(label.text, x, y);
  }
  ctx.restore();
}

new ResizeObserver(() => draw()).observe($("stage"));

/** The view under a pointer event and the pixel in it (view pixels, from its top-left corner). */
function hit(event) {
  const L = ui.layout;
  if (!L) return null;
  const rect = $("view").getBoundingClientRect();
  const px = (event.clientX - rect.left) * L.dpr;
  const py = (event.clientY - rect.top) * L.dpr;
  const vx = L.src.x + (px - L.dst.x) / L.scale;
  const vy = L.src.y + (py - L.dst.y) / L.scale;
  if (vx < L.src.x || vy < L.src.y || vx >= L.src.x + L.src.width || vy >= L.src.y + L.src.height) return null;
  const view = viewsOf(ui.meta).find((v) => vx >= v.x && vx < v.x + v.width && vy >= v.y && vy < v.y + v.height);
  return view ? { view, col: vx - view.x, row: vy - view.y, px, py } : null;
}

// ---------------------------------------------------------------- controls

function send(fields, key) {
  if (ui.joined && !FOLLOWER_OPS.has(fields.op)) {
    return flash("The presenter drives this view: you can turn and zoom the 3D view, show one view, or follow the presenter again.");
  }
  ui.stream?.control(fields, key);
}

export function cursorNow() {
  return ui.local?.cursor_mm ?? centre(ui.extent);
}

function setCursor(position) {
  ui.local.cursor_mm = position;
  send({ op: "cursor", position_mm: position.map((v) => Math.round(v * 1000) / 1000) });
}

export function centreOn(position) {
  setCursor(position);
  const c = centre(ui.extent);
  orbit({ pan_mm: position.map((v, i) => v - c[i]) });
}

function orbit(change) {
  const L = ui.local;
  Object.assign(L, change);
  L.pan_mm = [...L.pan_mm, 0, 0, 0].slice(0, 3);
  send({ op: "orbit", azimuth_deg: L.azimuth_deg, elevation_deg: L.elevation_deg, distance_scale: L.distance_scale, pan_mm: L.pan_mm });
}

function resetOrbit() {
  orbit({ azimuth_deg: 0, elevation_deg: 0, distance_scale: 1, pan_mm: [0, 0, 0] });
}

export function layerWindow(index) {
  const style = ui.local?.layers?.[String(index)] ?? {};
  const layer = ui.layers[index];
  if (style.window) return style.window;
  if (style.preset && layer?.presets?.[style.preset]) return layer.presets[style.preset];
  return layer?.window ?? [0.5, 1];
}

export function setLayer(index, fields) {
  if (!ui.local) return; // no state from the service yet
  send({ op: "layer", index, ...fields }, `layer${index}${Object.keys(fields).join()}`);
}

function step(viewName, slices) {
  const normal = sliceNormal(viewName);
  if (!normal || !ui.extent) return;
  const [lo, hi] = ui.extent;
  const c = cursorNow().map((v, i) => Math.min(hi[i], Math.max(lo[i], v + normal[i] * slices * ui.spacing)));
  setCursor(c);
}

export function control(fields, key) {
  send(fields, key);
}

const canvas = $("view");
canvas.addEventListener("contextmenu", (e) => e.preventDefault());
canvas.addEventListener("pointerdown", (e) => {
  const at = hit(e);
  if (!at || !ui.local) return;
  canvas.setPointerCapture(e.pointerId);
  const L = ui.local;
  ui.drag = { at, x: e.clientX, y: e.clientY, button: e.button, shift: e.shiftKey, moved: false,
    az: L.azimuth_deg, el: L.elevation_deg, pan: [...L.pan_mm, 0, 0, 0].slice(0, 3), window: null };
  if (at.view.view !== "3d" && e.button === 2) {
    const index = ui.panel.activeLayer;
    ui.drag.window = [...layerWindow(index)];
    ui.drag.layer = index;
  } else if (at.view.view !== "3d" && e.button === 0) {
    setCursor(viewPixelToWorld(at.view, at.col, at.row));
  }
});
canvas.addEventListener("pointermove", (e) => {
  const d = ui.drag;
  if (!d) return hover(e);
  const dx = e.clientX - d.x;
  const dy = e.clientY - d.y;
  if (Math.hypot(dx, dy) >= MOVE_PX) d.moved = true;
  const view = d.at.view;
  if (view.view === "3d") {
    if (d.shift || d.button === 1) {
      const { right, up } = orbitBasis(ui.local.azimuth_deg, ui.local.elevation_deg);
      const [lo, hi] = ui.extent;
      const size = Math.hypot(...hi.map((v, i) => v - lo[i]));
      const mm = (size * ui.local.distance_scale) / (view.height * ui.layout.scale / ui.layout.dpr);
      orbit({ pan_mm: d.pan.map((p, i) => p - (dx * right[i] - dy * up[i]) * mm) });
    } else {
      orbit({ azimuth_deg: d.az - dx * 0.4, elevation_deg: Math.max(-89, Math.min(89, d.el + dy * 0.4)) });
    }
  } else if (d.window) {
    const [c, w] = d.window;
    const width = Math.max(w * Math.exp(dx * 0.01), 1e-3);
    setLayer(d.layer, { window: [c - dy * w * 0.005, width] });
  } else if (d.button === 0) {
    const here = hit(e);
    if (here && here.view === view) setCursor(viewPixelToWorld(view, here.col, here.row));
  }
});
const endDrag = (e) => {
  const d = ui.drag;
  ui.drag = null;
  if (d && !d.moved && d.at.view.view !== "3d" && d.button === 0) {
    const contact = contactAt(d.at.view, ui.panel.contacts, d.at.col, d.at.row);
    if (contact) ui.timebar.selectContact(contact, e.shiftKey);
  }
};
canvas.addEventListener("pointerup", endDrag);
canvas.addEventListener("pointercancel", endDrag);
canvas.addEventListener("pointerleave", () => { $("tooltip").hidden = true; ui.hoverView = null; });
canvas.addEventListener("dblclick", (e) => { if (hit(e)?.view.view === "3d") resetOrbit(); });
canvas.addEventListener("wheel", (e) => {
  const at = hit(e);
  if (!at || !ui.local) return;
  e.preventDefault();
  if (at.view.view === "3d") {
    orbit({ distance_scale: Math.max(0.05, Math.min(20, ui.local.distance_scale * Math.exp(e.deltaY * 0.001))) });
  } else {
    step(at.view.view, e.deltaY < 0 ? 1 : -1);
  }
}, { passive: false });

function hover(e) {
  const at = hit(e);
  const tip = $("tooltip");
  ui.hoverView = at?.view.view ?? null;
  const contact = !at ? null : at.view.eye_mm ? contactAt3d(at.view, ui.panel.contacts, at.col, at.row)
    : at.view.view !== "3d" ? contactAt(at.view, ui.panel.contacts, at.col, at.row) : null;
  if (!contact) {
    tip.hidden = true;
    return;
  }
  const value = ui.timebar.valueOf(contact);
  tip.textContent = `${contact.name} (${contact.group})${value !== null ? ` · ${ui.timebar.featureName()} ${value.toFixed(2)}` : ""}`;
  tip.hidden = false;
  tip.style.left = `${at.px / ui.layout.dpr + 12}px`;
  tip.style.top = `${at.py / ui.layout.dpr + 12}px`;
}

// ---------------------------------------------------------------- keyboard, help, views

/** One view alone (rendered by the service at the full frame size), or "" for all four. */
export function maximise(view) {
  ui.maximise = view;
  $("maximise").value = view;
  if (ui.local) {
    ui.local.layout = view || null;
    send({ op: "layout", view: view || null });
  }
  draw(); // until the service's frame arrives, the view is cut out of the 2×2 frame
}

$("maximise").onchange = (e) => maximise(e.target.value);
$("help-button").onclick = () => { $("help").hidden = false; };
$("help-close").onclick = () => { $("help").hidden = true; };
document.addEventListener("keydown", (e) => {
  if (e.target instanceof HTMLInputElement || e.target instanceof HTMLSelectElement || !ui.local) {
    if (e.key === "Escape") $("help").hidden = true;
    return;
  }
  const views = { 1: "3d", 2: "axial", 3: "coronal", 4: "sagittal", 0: "" };
  if (e.key in views) maximise(views[e.key]);
  else if (e.key === "Escape") { $("help").hidden = true; maximise(""); }
  else if (e.key === "?") $("help").hidden = !$("help").hidden;
  else if (e.key === "ArrowUp" || e.key === "ArrowDown") step(sliceNormal(ui.hoverView) ? ui.hoverView : "axial", e.key === "ArrowUp" ? 1 : -1);
  else if (e.key === " ") ui.timebar.togglePlay();
  else if (e.key === "ArrowLeft" || e.key === "ArrowRight") ui.timebar.nudge((e.key === "ArrowLeft" ? -1 : 1) * (e.shiftKey ? 10 : 1));
  else if (e.key === "m") ui.panel.setMode(MODES[(MODES.indexOf(ui.local.mode) + 1) % MODES.length]);
  else if (e.key === "n") ui.panel.setConvention(ui.local.convention === "radiological" ? "neurological" : "radiological");
  else if (e.key === "r") resetOrbit();
  else return;
  e.preventDefault();
});

window.addEventListener("pagehide", () => ui.stream?.stop());

ui.panel = new Panel({ setLayer, layerWindow, control, centreOn, selectContact: (c, add) => ui.timebar.selectContact(c, add) });
ui.timebar = new TimeBar({ control, redraw: draw });
const currentCase = () => (ui.api && ui.caseRecord?.id === $("case-picker").value ? ui.caseRecord : null);
ui.pacs = new PacsPanel({ api: () => ui.api, reload: openCase, currentCase });
ui.register = new RegisterPanel({ api: () => ui.api, reload: openCase, currentCase, setLayer });
ui.present = new PresentPanel({ api: () => ui.api, session: () => ui.session, flash });
boot();
