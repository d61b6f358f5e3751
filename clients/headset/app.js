// The headset viewer (WebXR immersive VR): every XR frame the viewer's pose, with each eye's offset and frustum,
// goes to the render service, which renders both eyes with them; the latest video frame is drawn into each eye
// reprojected to the head pose of now. Browsers without immersive VR are sent to the Cardboard page.
import { openCatalogue } from "../shared/api.js";
import { shafts } from "../shared/geometry.js";
import { conjugate, rotate } from "../shared/quat.js";
import { StreamClient } from "../shared/stream.js";
import { poseFields, streamSizeFor } from "../shared/xr.js";
import { XrDisplay } from "./display.js";

const $ = (id) => document.getElementById(id);
const MAX_PIXELS = 2560 * 1440; // STEREOTAX_MAX_SESSION_PIXELS's default
const SCRUB_S_PER_S = 4; // thumbstick fully over: the time cursor moves 4 s per second
const PICK_MM = 8; // the trigger picks the contact within this distance of the controller's ray

const ui = { api: null, caseRecord: null, stream: null, display: null, session: null, shown: null, lastPose: null,
  contacts: [], buttons: new Map(), scrubbed: 0, reprojection: null, xrFrames: 0, origin: null,
  sentAt: new Map(), latency: [], positionErrorMm: [] };
window.stereotax = ui; // for the browser tests and for support

function keep(list, value, most = 2000) {
  list.push(value);
  if (list.length > most) list.shift();
}

function status(text) {
  $("start-status").textContent = text;
}

async function boot() {
  // Some browsers never answer without a headset attached: no answer in 2 s is a no.
  const asked = navigator.xr?.isSessionSupported?.("immersive-vr").catch(() => false) ?? Promise.resolve(false);
  const supported = await Promise.race([asked, new Promise((ok) => setTimeout(() => ok(false), 2000))]);
  if (!supported) return location.replace(`/cardboard${location.search}${location.hash}`);
  const opened = await openCatalogue(boot, status);
  if (!opened) return;
  ui.api = opened.api;
  const picker = $("case-picker");
  picker.innerHTML = "";
  for (const c of opened.cases) picker.add(new Option(c.label, c.id));
  if (!opened.cases.length) return status("No cases yet: import a study first.");
  const wanted = new URLSearchParams(location.search).get("case");
  picker.value = opened.cases.some((c) => c.id === wanted) ? wanted : opened.cases[0].id;
  $("enter").disabled = false;
  $("enter").onclick = () => enter(picker.value).catch((exc) => status(`Could not enter VR: ${exc.message}`));
}

async function enter(caseId) {
  $("enter").disabled = true;
  ui.caseRecord = await ui.api.get(`/api/v1/cases/${caseId}`);
  ui.contacts = shafts(ui.caseRecord).flatMap((g) => g.contacts).filter((c) => c.position_mm);
  const session = await navigator.xr.requestSession("immersive-vr");
  ui.session = session;
  const canvas = $("xr");
  const gl = canvas.getContext("webgl", { xrCompatible: true, antialias: false, alpha: false });
  await gl.makeXRCompatible?.();
  const layer = new XRWebGLLayer(session, gl);
  session.updateRenderState({ baseLayer: layer });
  const space = await session.requestReferenceSpace("local");
  ui.display = await XrDisplay.create(gl, $("video"));
  const [w, h] = streamSizeFor(layer.framebufferWidth, layer.framebufferHeight, MAX_PIXELS);
  ui.stream = new StreamClient(ui.api, { caseId, client: "headset", width: w, height: h, video: $("video") });
  ui.stream.addEventListener("displayed", (e) => {
    if (e.detail.meta) ui.shown = e.detail.meta;
    if (e.detail.latencyMs !== null) keep(ui.latency, e.detail.latencyMs);
  });
  ui.stream.addEventListener("frame", (e) => { if (!ui.shown) ui.shown = e.detail; });
  session.addEventListener("end", () => ui.stream?.stop());
  await ui.stream.start();
  status("In VR.");
  const onFrame = (t, frame) => {
    session.requestAnimationFrame(onFrame);
    const pose = frame.getViewerPose(space);
    if (!pose) return;
    ui.xrFrames += 1;
    const fields = poseFields(pose, ui.origin);
    if (!ui.origin) ui.origin = fields.position_mm; // where the head started is the viewing position
    const sent = ui.stream.pose(fields.orientation, fields.position_mm, fields.eyes);
    if (sent) {
      ui.lastPose = fields;
      ui.sentAt.set(sent.seq, fields.position_mm);
      if (ui.sentAt.size > 2000) ui.sentAt.delete(ui.sentAt.keys().next().value);
    }
    // What is left after the rotational timewarp: how far the head moved since the pose the frame on screen shows.
    const then = ui.shown ? ui.sentAt.get(ui.shown.pose_seq) : null;
    if (then) keep(ui.positionErrorMm, Math.hypot(...fields.position_mm.map((v, i) => v - then[i])));
    ui.reprojection = ui.display.draw(layer, pose, ui.shown);
    controllers(frame, space, fields, t);
  };
  session.requestAnimationFrame(onFrame);
}

/** Controllers: trigger sets the cursor at the pointed contact, the thumbstick scrubs time, A/X recenters. */
function controllers(frame, space, head, t) {
  for (const source of ui.session.inputSources) {
    const pad = source.gamepad;
    if (!pad) continue;
    const pressed = (i) => pad.buttons[i]?.pressed ?? false;
    const was = ui.buttons.get(source) ?? [];
    const edge = (i) => pressed(i) && !was[i];
    if (edge(0)) pick(frame.getPose(source.targetRaySpace, space), head);
    if (edge(4)) {
      ui.stream.control({ op: "recenter" });
      ui.origin = null; // the head's place now is the viewing position again
    }
    ui.buttons.set(source, pad.buttons.map((b) => b.pressed));
    const x = pad.axes[2] ?? 0;
    if (Math.abs(x) > 0.3) scrub(x, t);
  }
}

function scrub(x, t) {
  const controls = ui.stream.controls;
  if (!controls || t - ui.scrubbed < 100) return;
  const dt = (t - (ui.scrubbed || t - 100)) / 1000;
  ui.scrubbed = t;
  const now = ui.shown?.time_s ?? controls.time_s ?? 0;
  ui.stream.control({ op: "time", t_s: Math.max(0, now + x * SCRUB_S_PER_S * dt) });
}

/** The contact nearest the controller's ray (world mm, through the rendered frame's head frame), as the cursor. */
function pick(rayPose, head) {
  const meta = ui.shown;
  if (!rayPose || !meta?.views?.length) return;
  const [eyeL, eyeR] = meta.views;
  const [right, up, forward] = eyeL.eye_axes;
  const centre = eyeL.eye_mm.map((v, i) => (v + eyeR.eye_mm[i]) / 2);
  const inverse = conjugate(head.orientation);
  const p = rayPose.transform.position;
  const rel = rotate(inverse, [p.x * 1000 - head.position_mm[0], p.y * 1000 - head.position_mm[1], p.z * 1000 - head.position_mm[2]]);
  const o = rayPose.transform.orientation;
  const dir = rotate(inverse, rotate([o.w, o.x, o.y, o.z], [0, 0, -1]));
  const toWorld = (v) => [0, 1, 2].map((i) => right[i] * v[0] + up[i] * v[1] - forward[i] * v[2]);
  const origin = toWorld(rel).map((v, i) => v + centre[i]);
  const d = toWorld(dir);
  let best = null;
  for (const c of ui.contacts) {
    const w = c.position_mm.map((v, i) => v - origin[i]);
    const along = w[0] * d[0] + w[1] * d[1] + w[2] * d[2];
    if (along <= 0) continue;
    const off = Math.hypot(...w.map((v, i) => v - along * d[i]));
    if (off < PICK_MM && (!best || off < best.off)) best = { c, off };
  }
  if (!best) return;
  ui.stream.control({ op: "cursor", position_mm: best.c.position_mm });
  ui.stream.control({ op: "select", contacts: [best.c.name] });
}

window.addEventListener("pagehide", () => ui.stream?.stop());
boot();
