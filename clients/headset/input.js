// The headset's hands: select (a controller's trigger, a tracked hand's pinch) on the wrist menu chooses the entry
// pointed at, elsewhere puts the cursor on the pointed contact; squeeze grabs the volume, which moves and turns with
// the hand until released; a thumbstick scrubs time; A or X recenters.
import { choose } from "../shared/actions.js";
import { conjugate, rotate } from "../shared/quat.js";
import { UNPLACED, grabbed, rigid } from "../shared/xr.js";

const SCRUB_S_PER_S = 4; // thumbstick fully over: the time cursor moves 4 s per second
const PICK_MM = 8; // select picks the contact within this distance of the ray

const ray = (pose) => {
  const p = pose.transform.position;
  const o = pose.transform.orientation;
  return { origin: [p.x, p.y, p.z], direction: rotate([o.w, o.x, o.y, o.z], [0, 0, -1]) };
};

export class Input {
  /** `ui` the page's state (stream, shown, contacts, origin, placement, menu, layerMode, extent). */
  constructor(ui, session, space) {
    Object.assign(this, { ui, session, space });
    this.buttons = new Map();
    this.grab = null; // { source, start: rigid pose, placed }
    this.scrubbed = 0; // when the thumbstick last moved the time cursor (0: not scrubbing)
    this.scrubTo = null; // where the scrub has taken the time cursor
    this.scrubber = null; // the input source whose thumbstick scrubs
    this.head = null; // the pose fields of this frame's head
    session.addEventListener("select", (e) => this.select(e));
    session.addEventListener("squeezestart", (e) => this.squeezeStart(e));
    session.addEventListener("squeezeend", (e) => this.squeezeEnd(e));
  }

  select(e) {
    const pose = e.frame.getPose(e.inputSource.targetRaySpace, this.space);
    if (!pose || !this.head) return;
    const r = ray(pose);
    const entry = e.inputSource !== this.ui.menu.hand ? this.ui.menu.pointed(r.origin, r.direction) : null;
    if (entry) return this.chosen(entry.id);
    if (!this.ui.joined) this.pick(pose); // a follower's cursor is the presenter's
  }

  chosen(id) {
    const ui = this.ui;
    ui.layerMode = choose(id, ui.stream, { extent: ui.extent, shownTime: ui.shown?.time_s, layerMode: ui.layerMode });
    if (id === "recenter") this.recentred();
  }

  recentred() {
    this.ui.origin = null; // the head's place now is the viewing position again
    this.ui.placement = UNPLACED; // and the volume is back in front (the server resets it with the recenter)
    this.grab = null;
  }

  squeezeStart(e) {
    const pose = e.frame.getPose(e.inputSource.gripSpace ?? e.inputSource.targetRaySpace, this.space);
    if (!pose || !this.ui.origin) return;
    this.grab = { source: e.inputSource, start: rigid(pose.transform, this.ui.origin), placed: this.ui.placement };
  }

  squeezeEnd(e) {
    if (this.grab?.source !== e.inputSource) return;
    this.moveGrabbed(e.frame);
    this.grab = null;
  }

  /** The volume where the hand has taken it (the stream coalesces the controls of a fast hand). */
  moveGrabbed(frame) {
    const g = this.grab;
    const pose = frame.getPose(g.source.gripSpace ?? g.source.targetRaySpace, this.space);
    if (!pose) return;
    const placement = grabbed(g.start, rigid(pose.transform, this.ui.origin), g.placed);
    if (JSON.stringify(placement) === JSON.stringify(this.ui.placement)) return;
    this.ui.placement = placement;
    this.ui.stream.control({ op: "place", placement });
  }

  /** Every XR frame: the grab follows the hand, the menu's pointed entry, the gamepads' buttons and thumbsticks. */
  frame(frame, head, t) {
    this.head = head;
    if (this.grab) this.moveGrabbed(frame);
    let hover = null;
    for (const source of this.session.inputSources) {
      if (source !== this.ui.menu.hand && !hover) {
        const pose = frame.getPose(source.targetRaySpace, this.space);
        const r = pose ? ray(pose) : null;
        if (r) hover = this.ui.menu.pointed(r.origin, r.direction);
      }
      const pad = source.gamepad;
      if (!pad) continue;
      const was = this.buttons.get(source) ?? [];
      if (pad.buttons[4]?.pressed && !was[4]) {
        this.ui.stream.control({ op: "recenter" });
        this.recentred();
      }
      this.buttons.set(source, pad.buttons.map((b) => b.pressed));
      const x = pad.axes[2] ?? 0;
      if (Math.abs(x) > 0.3 && !this.ui.joined) { // a follower's time is the presenter's
        this.scrubber = source;
        this.scrub(x, t);
      } else if (source === this.scrubber) {
        Object.assign(this, { scrubber: null, scrubbed: 0, scrubTo: null }); // released: the scrub is over
      }
    }
    this.ui.menu.hover = hover;
  }

  /** The thumbstick over: the time cursor moves from where it was when the scrub began, at the stick's rate (the
   * target is kept here: the server's state and the frame on screen trail the controls sent). */
  scrub(x, t) {
    const controls = this.ui.stream.controls;
    if (!controls || (this.scrubbed && t - this.scrubbed < 100)) return;
    const dt = this.scrubbed ? Math.min(t - this.scrubbed, 250) / 1000 : 0.1;
    this.scrubbed = t;
    if (this.scrubTo === null) {
      this.scrubTo = controls.playing ? (this.ui.shown?.time_s ?? controls.time_s ?? 0) : (controls.time_s ?? this.ui.shown?.time_s ?? 0);
    }
    this.scrubTo = Math.max(0, this.scrubTo + x * SCRUB_S_PER_S * dt);
    this.ui.stream.control({ op: "time", t_s: this.scrubTo });
  }

  /** The contact nearest the ray (world mm, through the rendered frame's head frame) becomes the cursor. */
  pick(rayPose) {
    const meta = this.ui.shown;
    const head = this.head;
    if (!meta?.views?.length) return;
    const [eyeL, eyeR] = meta.views;
    const [right, up, forward] = eyeL.eye_axes;
    const centre = eyeL.eye_mm.map((v, i) => (v + eyeR.eye_mm[i]) / 2);
    const inverse = conjugate(head.orientation);
    const at = rigid(rayPose.transform, this.ui.origin).position_mm;
    const rel = rotate(inverse, at.map((v, i) => v - head.position_mm[i]));
    const dir = rotate(inverse, ray(rayPose).direction);
    const toWorld = (v) => [0, 1, 2].map((i) => right[i] * v[0] + up[i] * v[1] - forward[i] * v[2]);
    const origin = toWorld(rel).map((v, i) => v + centre[i]);
    const d = toWorld(dir);
    let best = null;
    for (const c of this.ui.contacts) {
      const w = c.position_mm.map((v, i) => v - origin[i]);
      const along = w[0] * d[0] + w[1] * d[1] + w[2] * d[2];
      if (along <= 0) continue;
      const off = Math.hypot(...w.map((v, i) => v - along * d[i]));
      if (off < PICK_MM && (!best || off < best.off)) best = { c, off };
    }
    if (!best) return;
    this.ui.stream.control({ op: "cursor", position_mm: best.c.position_mm });
    this.ui.stream.control({ op: "select", contacts: [best.c.name] });
  }
}
