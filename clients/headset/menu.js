// The wrist menu: a panel by the left hand (controller or tracked hand) while its palm is turned to the head,
// listing the menu's entries (shared/actions.js) with what is on; the other hand points at one and selects it.
import { menuEntries } from "../shared/actions.js";
import { program, quad, source, texture, useQuad } from "../shared/gl.js";
import { rotate } from "../shared/quat.js";
import { panelHit } from "../shared/xr.js";

const SIZE_M = [0.16, 0.04]; // each row 16 × 4 cm
const BEYOND_M = 0.06; // the panel's bottom edge beyond the grip, along the thumb
const OUT_M = 0.03; // and off the palm
const FACING = 0.7; // shown while the palm is within 45° of the direction to the head
const ROW_PX = [512, 128];

/** An entry's text with what is on now (the server's controls). */
function label(entry, controls, layerMode, volumes) {
  const on = (yes) => (yes ? "on" : "off");
  switch (entry.id) {
    case "layer": return `layers: ${layerMode === 0 ? "all" : volumes[layerMode - 1]?.modality ?? "all"}`;
    case "play": return controls?.playing ? "pause" : "play";
    case "crop": return `crop: ${on(controls?.crop_mm)}`;
    case "activity": return "activity";
    default: return "recenter";
  }
}

/** Column-major 4×4 product a·b. */
function mul4(a, b) {
  const out = new Float32Array(16);
  for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) {
    let s = 0;
    for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
    out[c * 4 + r] = s;
  }
  return out;
}

export class WristMenu {
  static async create(gl) {
    const [vert, frag] = await Promise.all([source("headset/menu.vert"), source("headset/menu.frag")]);
    return new WristMenu(gl, vert, frag);
  }

  constructor(gl, vert, frag) {
    Object.assign(this, { gl }, program(gl, vert, frag, "wrist menu"));
    this.quad = quad(gl);
    this.tex = texture(gl);
    this.canvas = document.createElement("canvas");
    this.entries = [];
    this.panel = null; // where it is this frame (reference space, metres), null while hidden
    this.hover = null; // the entry pointed at
    this.key = null;
    this.following = false; // a presentation's follower: only recenter (the rest is the presenter's)
  }

  /** This frame's place: beside the left hand's palm, shown while the palm is turned to the head (`head` metres).
   * The left grip's +X comes out of the palm, its -Z along the thumb (WebXR's grip space): the panel faces out of
   * the palm, its up along the thumb, its bottom edge a little beyond the hand. */
  place(frame, space, sources, head) {
    const hand = [...sources].find((s) => s.handedness === "left" && s.gripSpace);
    const grip = hand ? frame.getPose(hand.gripSpace, space) : null;
    this.hand = hand ?? null;
    this.panel = null;
    if (!grip) return;
    const o = grip.transform.orientation;
    const q = [o.w, o.x, o.y, o.z];
    const p = grip.transform.position;
    const [normal, up, right] = [rotate(q, [1, 0, 0]), rotate(q, [0, 0, -1]), rotate(q, [0, -1, 0])];
    const height = SIZE_M[1] * (this.entries.length || 1);
    const centre = [p.x, p.y, p.z].map((v, i) => v + up[i] * (BEYOND_M + height / 2) + normal[i] * OUT_M);
    const toHead = head.map((v, i) => v - centre[i]);
    if ((normal[0] * toHead[0] + normal[1] * toHead[1] + normal[2] * toHead[2]) / Math.hypot(...toHead) < FACING) return;
    this.panel = { centre, right, up, normal, size: [SIZE_M[0], height] };
  }

  /** The entry a ray (origin, direction, metres) points at, or null. */
  pointed(origin, direction) {
    const uv = this.panel ? panelHit(this.panel, origin, direction) : null;
    return uv ? this.entries[Math.min(this.entries.length - 1, Math.floor((1 - uv[1]) * this.entries.length))] : null;
  }

  /** Redraw the picture when the entries, what is on, or the entry pointed at changed. */
  update(session, controls, layerMode) {
    const layers = session?.layers ?? [];
    this.entries = menuEntries(layers).filter((e) => !this.following || e.id === "recenter");
    const volumes = layers.filter((l) => l.modality !== "ACTIVITY");
    const rows = this.entries.map((e) => label(e, controls, layerMode, volumes));
    const key = JSON.stringify([rows, this.hover?.id]);
    if (key === this.key) return;
    this.key = key;
    const c = this.canvas;
    [c.width, c.height] = [ROW_PX[0], ROW_PX[1] * rows.length];
    const ctx = c.getContext("2d");
    ctx.fillStyle = "rgba(27,32,38,0.92)";
    ctx.fillRect(0, 0, c.width, c.height);
    ctx.textBaseline = "middle";
    ctx.font = "bold 56px system-ui, sans-serif";
    rows.forEach((text, k) => {
      if (this.entries[k].id === this.hover?.id) {
        ctx.fillStyle = "rgba(79,179,255,0.95)";
        ctx.fillRect(8, k * ROW_PX[1] + 8, c.width - 16, ROW_PX[1] - 16);
      }
      ctx.fillStyle = "#fff";
      ctx.fillText(text, 40, (k + 0.5) * ROW_PX[1]);
    });
    const gl = this.gl;
    gl.bindTexture(gl.TEXTURE_2D, this.tex);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, c);
  }

  /** Draw the panel into each eye of the XR framebuffer, over the video. */
  draw(layer, viewerPose) {
    if (!this.panel) return;
    const gl = this.gl;
    const { centre, right, up, normal, size } = this.panel;
    const model = new Float32Array([...right.map((v) => v * size[0]), 0, ...up.map((v) => v * size[1]), 0, ...normal, 0, ...centre, 1]);
    useQuad(gl, this, this.quad, this.tex, "u_menu");
    gl.enable(gl.BLEND);
    gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
    for (const view of viewerPose.views) {
      const vp = layer.getViewport(view);
      gl.viewport(vp.x, vp.y, vp.width, vp.height);
      gl.uniformMatrix4fv(this.u.u_mvp, false, mul4(view.projectionMatrix, mul4(view.transform.inverse.matrix, model)));
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    }
    gl.disable(gl.BLEND);
  }
}
