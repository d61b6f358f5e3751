// The Cardboard viewer: head orientation from the phone's motion sensors goes to the render service every animation
// frame; the latest stereo frame is reprojected to the head pose of now and pre-distorted for the lenses, so turning
// the head feels immediate even when the network and the server add 50–100 ms. One tap opens a ring menu. Shaft names,
// the contact under the reticle and the colour bar are text drawn here (overlay.js), not in the video.
import { choose } from "../shared/actions.js";
import { openCatalogue } from "../shared/api.js";
import { barTitle, loadScales } from "../shared/colourbar.js";
import { FEATURES, featureValue, loadOverview } from "../shared/features.js";
import { caseExtent, shafts } from "../shared/geometry.js";
import { joinOnStartScreen, takeJoinCode } from "../shared/presentation.js";
import { axisAngle, conjugate, fromDeviceOrientation, multiply, rotate } from "../shared/quat.js";
import { StreamClient } from "../shared/stream.js";
import { streamSize } from "../shared/viewer.js";
import { Display } from "./display.js";
import { Overlay, menuItems, reticleContact } from "./overlay.js";

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const TAP_PX = 10;
const OVERVIEW_POINTS = 600; // time buckets of the feature overview the reticle's contact value is read from

const ui = {
  api: null, caseRecord: null, stream: null, display: null, sensor: null, joined: null,
  drag: { yaw: 0, pitch: 0 }, shown: null, menu: null, highlighted: null, layerMode: 0, latency: [], serverMs: [],
  displayed: [], poses: 0, items: [], groups: [], contacts: [],
  overview: null, scales: null, overlay: null, reticle: null,
};
window.stereotax = ui; // for the browser tests and for support

function status(text) {
  $("start-status").textContent = text;
}

async function boot() {
  const code = takeJoinCode();
  if (code) return follow(code);
  const opened = await openCatalogue(boot, status);
  if (!opened) return;
  ui.api = opened.api;
  const cases = opened.cases;
  const picker = $("case-picker");
  picker.innerHTML = "";
  for (const c of cases) picker.add(new Option(c.label, c.id));
  if (!cases.length) return status("No cases yet: import a study first.");
  const wanted = params.get("case");
  picker.value = cases.some((c) => c.id === wanted) ? wanted : cases[0].id;
  $("enter").disabled = false;
  $("enter").onclick = () => enter(picker.value);
  if (!window.isSecureContext) status("This page is not secure (http): phones give motion sensors only to https pages. Drag to look.");
}

/** The stream's size: the asked one (?size=), never more than the panel shows. */
function streamDims() {
  const dpr = window.devicePixelRatio || 1;
  const asked = (params.get("size") ?? "1280x640").split("x").map(Number);
  return streamSize(asked, window.innerWidth * dpr, window.innerHeight * dpr);
}

/** A presentation's follower: joined with the code alone (no case to pick, no sign-in); entering needs a tap. */
async function follow(code) {
  ui.joined = await joinOnStartScreen(code, "cardboard", streamDims(),
    { picker: $("case-picker"), button: $("enter"), label: "Tap to join the presentation", status, enter });
  if (ui.joined) ui.api = ui.joined.api;
}

async function enter(caseId) {
  $("enter").disabled = true;
  // iOS asks for motion-sensor permission, and only from a tap.
  if (typeof DeviceOrientationEvent !== "undefined" && typeof DeviceOrientationEvent.requestPermission === "function") {
    try {
      if ((await DeviceOrientationEvent.requestPermission()) !== "granted") status("Motion sensors were refused: drag to look.");
    } catch {
      status("Motion sensors are not available: drag to look.");
    }
  }
  if (params.get("fullscreen") !== "0") {
    await document.documentElement.requestFullscreen?.().catch(() => {});
    await screen.orientation?.lock?.("landscape").catch(() => {});
  }
  try {
    ui.caseRecord = await ui.api.get(`/api/v1/cases/${caseId}`);
    ui.extent = caseExtent(ui.caseRecord);
    ui.groups = shafts(ui.caseRecord);
    ui.contacts = ui.groups.flatMap((g) => g.contacts).filter((c) => c.position_mm);
  } catch (exc) {
    $("enter").disabled = false;
    return status(`The case could not be opened: ${exc.message}`);
  }
  $("start").hidden = true;
  $("display").hidden = false;
  $("hud").hidden = false;
  ui.display = await Display.create($("display"), $("video"));
  ui.overlay = new Overlay();
  loadScales().then((s) => { ui.scales = s; });
  if (params.get("distortion") === "0") ui.display.distort = false;
  if (params.get("screen_mm")) ui.display.screenMm = Number(params.get("screen_mm"));
  const [w, h] = ui.joined ? [ui.joined.session.width, ui.joined.session.height] : streamDims();
  ui.stream = new StreamClient(ui.api, { caseId, client: "cardboard", width: w, height: h, video: $("video") });
  ui.stream.addEventListener("status", (e) => { ui.state = e.detail; });
  ui.stream.addEventListener("state", () => refreshOverview());
  ui.stream.addEventListener("frame", (e) => { if (!ui.shown) ui.shown = e.detail; });
  ui.stream.addEventListener("displayed", (e) => {
    const { meta, latencyMs } = e.detail;
    if (meta) ui.shown = meta;
    const now = performance.now();
    ui.displayed.push(now);
    while (ui.displayed[0] < now - 1000) ui.displayed.shift();
    if (latencyMs !== null) {
      ui.latency.push(latencyMs);
      ui.serverMs.push(meta.sent_ms - meta.received_ms); // of that latency, the time in the service
      if (ui.latency.length > 600) ui.latency.shift();
      if (ui.serverMs.length > 600) ui.serverMs.shift();
    }
  });
  try {
    await ui.stream.start(ui.joined?.session ?? null);
  } catch (exc) {
    $("hud").textContent = `The stream could not start: ${exc.message}`;
    return;
  }
  // A follower's menu holds only what changes its own view: the presenter drives layers, crop and time.
  ui.items = menuItems(ui.stream.session?.layers ?? []).filter((item) => !ui.joined || item.id === "recenter");
  requestAnimationFrame(loop);
}

/** The feature overview of the case's recording for the session's feature (the reticle's contact value). */
async function refreshOverview() {
  const feature = ui.stream.controls?.feature ?? "hg_power";
  const rec = (ui.caseRecord.ieeg ?? [])[0];
  if (!rec || ui.overviewFor === feature) return;
  ui.overviewFor = feature;
  ui.overview = await loadOverview(ui.api, ui.caseRecord.id, rec, feature, OVERVIEW_POINTS);
}

/** Shaft names for the frame on screen, and the HUD: the reticle's contact and, with a time cursor, the colour bar. */
function overlays(q) {
  const video = $("video");
  if (ui.shown?.views && video.videoWidth && ui.overlay.drawLabels(ui.shown, ui.groups, video.videoWidth, video.videoHeight)) {
    ui.display.upload("labels", ui.overlay.labels);
  }
  const t = ui.shown?.time_s ?? ui.stream.controls?.time_s ?? null;
  ui.reticle = ui.shown ? reticleContact(ui.shown, q, ui.contacts) : null;
  const value = ui.reticle ? featureValue(ui.overview, ui.reticle, t) : null;
  const feature = ui.stream.controls?.feature ?? "hg_power";
  const bar = ui.scales && t !== null && (ui.caseRecord.ieeg ?? []).length
    ? { scales: ui.scales, title: barTitle(FEATURES[feature] ?? feature, ui.scales), subtitle: `t = ${t.toFixed(1)} s` } : null;
  if (ui.overlay.drawHud(ui.reticle, value, bar)) ui.display.upload("hud", ui.overlay.hud);
}

/** The head orientation now: the sensors' once they have spoken (a still phone may fall silent), else drag to look. */
function head() {
  if (ui.sensor) return ui.sensor;
  return multiply(axisAngle([0, 1, 0], ui.drag.yaw), axisAngle([1, 0, 0], ui.drag.pitch));
}

function loop() {
  const q = head();
  if (ui.stream.pose(q)) ui.poses += 1;
  if (ui.menu) {
    // Where the reticle points, in the plane of the menu.
    const d = rotate(multiply(conjugate(ui.menu.rotation), q), [0, 0, -1]); // the reticle, in the menu's frame
    const p = d[2] < 0 ? [d[0] / -d[2], d[1] / -d[2]] : [9, 9];
    const near = ui.items.find((it) => Math.hypot(it.at[0] - p[0], it.at[1] - p[1]) < 0.08)?.id ?? null;
    if (near !== ui.highlighted) {
      ui.highlighted = near;
      ui.display.drawMenu(ui.items, near);
    }
  }
  overlays(q);
  ui.display.draw(q, ui.shown, ui.menu);
  hud();
  requestAnimationFrame(loop);
}

function hud() {
  const s = ui.state ?? { state: "connecting" };
  const sorted = [...ui.latency.slice(-60)].sort((a, b) => a - b);
  const p50 = sorted.length ? Math.round(sorted[Math.floor(sorted.length / 2)]) : null;
  const text = s.state === "streaming"
    ? `${ui.joined ? "following · " : ""}${ui.displayed.length} fps${p50 !== null ? ` · ${p50} ms` : ""}${ui.menu ? " · look at an item, tap" : ""}`
    : s.message || s.state;
  if ($("hud").textContent !== text) $("hud").textContent = text;
}

function chosen(id) {
  ui.layerMode = choose(id, ui.stream, { extent: ui.extent, shownTime: ui.shown?.time_s, layerMode: ui.layerMode });
  if (id === "recenter") ui.drag = { yaw: 0, pitch: 0 };
}

function tap() {
  if (!ui.menu) {
    ui.menu = { rotation: head() };
    ui.highlighted = null;
    ui.display.drawMenu(ui.items, null);
    return;
  }
  const id = ui.highlighted;
  ui.menu = null;
  if (id) chosen(id);
}

window.addEventListener("deviceorientation", (e) => {
  if (e.alpha === null || e.beta === null || e.gamma === null) return;
  const angle = screen.orientation?.angle ?? window.orientation ?? 0;
  ui.sensor = fromDeviceOrientation(e.alpha, e.beta, e.gamma, angle);
});

const canvas = $("display");
let press = null;
canvas.addEventListener("pointerdown", (e) => {
  canvas.setPointerCapture(e.pointerId);
  press = { x: e.clientX, y: e.clientY, yaw: ui.drag.yaw, pitch: ui.drag.pitch, moved: false };
});
canvas.addEventListener("pointermove", (e) => {
  if (!press) return;
  const dx = e.clientX - press.x;
  const dy = e.clientY - press.y;
  if (Math.hypot(dx, dy) > TAP_PX) press.moved = true;
  // Drag the scene: moving the pointer right turns the head left, as dragging a photo sphere.
  const perPx = 1.2 / (canvas.clientWidth / 2);
  ui.drag = { yaw: press.yaw + dx * perPx, pitch: Math.max(-1.5, Math.min(1.5, press.pitch + dy * perPx)) };
});
canvas.addEventListener("pointerup", () => {
  if (press && !press.moved) tap();
  press = null;
});
document.addEventListener("keydown", (e) => {
  if (e.key === " " || e.key === "Enter") tap();
});
window.addEventListener("pagehide", () => ui.stream?.stop());
boot();
