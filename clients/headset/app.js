// The headset viewer (WebXR immersive VR): every XR frame the viewer's pose, with each eye's offset and frustum,
// goes to the render service, which renders both eyes with them; the latest video frame is drawn into each eye
// reprojected to the head pose of now. Browsers without immersive VR are sent to the Cardboard page.
import { openCatalogue } from "../shared/api.js";
import { joinOnStartScreen, takeJoinCode } from "../shared/presentation.js";
import { caseExtent, centre, shafts } from "../shared/geometry.js";
import { StreamClient } from "../shared/stream.js";
import { UNPLACED, eyeMoves, poseFields, streamSizeFor } from "../shared/xr.js";
import { XrDisplay } from "./display.js";
import { Input } from "./input.js";
import { WristMenu } from "./menu.js";

const $ = (id) => document.getElementById(id);
const MAX_PIXELS = 2560 * 1440; // STEREOTAX_MAX_SESSION_PIXELS's default
const FOLLOWER_FRAMEBUFFER = [3840, 1920]; // a follower's frame before its headset is known: two 1920² eyes

const ui = { api: null, joined: null, inVr: false, caseRecord: null, stream: null, display: null, menu: null,
  input: null, session: null, shown: null, lastPose: null, contacts: [], extent: null, centre: null, layerMode: 0, placement: UNPLACED,
  planar: true, // positional reprojection (false: rotation only, to compare)
  reprojection: null, xrFrames: 0, origin: null, headM: null, capture: null, captured: null, sentAt: new Map(),
  latency: [], positionErrorMm: [] };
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
  const code = takeJoinCode();
  if (code) return follow(code);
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

/** A presentation's follower: joined with the code alone (no case to pick, no sign-in), at a headset's usual size
 * (the session's size is fixed when it is made, before the headset's framebuffer is known). */
async function follow(code) {
  ui.joined = await joinOnStartScreen(code, "headset", streamSizeFor(...FOLLOWER_FRAMEBUFFER, MAX_PIXELS),
    { picker: $("case-picker"), button: $("enter"), label: "Enter VR: join the presentation", status,
      enter: (caseId) => enter(caseId).catch((exc) => status(`Could not enter VR: ${exc.message}`)) });
  if (ui.joined) ui.api = ui.joined.api;
}

async function enter(caseId) {
  $("enter").disabled = true;
  ui.caseRecord = await ui.api.get(`/api/v1/cases/${caseId}`);
  ui.contacts = shafts(ui.caseRecord).flatMap((g) => g.contacts).filter((c) => c.position_mm);
  ui.extent = caseExtent(ui.caseRecord);
  ui.centre = centre(ui.extent);
  // Hands where the runtime offers them (Quest: hand tracking); controllers otherwise.
  const session = await navigator.xr.requestSession("immersive-vr", { optionalFeatures: ["hand-tracking"] });
  ui.session = session;
  ui.inVr = true;
  const canvas = $("xr");
  const gl = canvas.getContext("webgl", { xrCompatible: true, antialias: false, alpha: false });
  await gl.makeXRCompatible?.();
  const layer = new XRWebGLLayer(session, gl);
  session.updateRenderState({ baseLayer: layer });
  const space = await session.requestReferenceSpace("local");
  ui.display = await XrDisplay.create(gl, $("video"));
  ui.menu = await WristMenu.create(gl);
  ui.menu.following = Boolean(ui.joined);
  ui.input = new Input(ui, session, space);
  const [w, h] = ui.joined ? [ui.joined.session.width, ui.joined.session.height]
    : streamSizeFor(layer.framebufferWidth, layer.framebufferHeight, MAX_PIXELS);
  ui.stream = new StreamClient(ui.api, { caseId, client: "headset", width: w, height: h, video: $("video") });
  ui.stream.addEventListener("displayed", (e) => {
    if (e.detail.meta) ui.shown = e.detail.meta;
    if (e.detail.latencyMs !== null) keep(ui.latency, e.detail.latencyMs);
  });
  ui.stream.addEventListener("frame", (e) => { if (!ui.shown) ui.shown = e.detail; });
  ui.stream.addEventListener("status", (e) => {
    if (e.detail.state !== "ended") return;
    status(e.detail.message); // the followed presentation is over: out of VR, with the page saying so
    session.end().catch(() => {});
  });
  session.addEventListener("end", () => {
    ui.inVr = false;
    ui.stream?.stop();
  });
  await ui.stream.start(ui.joined?.session ?? null);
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
    const head = pose.transform.position;
    ui.headM = [head.x, head.y, head.z]; // in the 'local' space, metres (for the tests and for support)
    ui.menu.place(frame, space, session.inputSources, ui.headM);
    ui.input.frame(frame, fields, t);
    ui.menu.update(ui.stream.session, ui.stream.controls, ui.layerMode);
    const moves = ui.planar && ui.shown ? eyeMoves(ui.shown, then, fields, ui.centre) : null;
    ui.reprojection = ui.display.draw(layer, pose, ui.shown, moves);
    ui.menu.draw(layer, pose);
    if (ui.capture) captureNow(gl);
  };
  session.requestAnimationFrame(onFrame);
}

/** For the tests and for support: the pixels of `ui.capture` ({x, y, width, height}, GL's window coordinates) in
 * the XR framebuffer, right after this frame's drawing (RGBA rows from the bottom, base64). */
function captureNow(gl) {
  const { x, y, width, height } = ui.capture;
  const pixels = new Uint8Array(width * height * 4);
  gl.readPixels(x, y, width, height, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
  let binary = "";
  for (let i = 0; i < pixels.length; i += 0x8000) binary += String.fromCharCode(...pixels.subarray(i, i + 0x8000));
  ui.captured = { ...ui.capture, frame: ui.shown?.frame ?? null, pixels: btoa(binary) };
  ui.capture = null;
}

window.addEventListener("pagehide", () => ui.stream?.stop());
boot();
