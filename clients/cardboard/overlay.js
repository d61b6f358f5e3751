// What the Cardboard page draws over the video as text, crisp at any video quality: shaft names at their entry
// points in each eye (drawn into the frame's own picture space, so timewarp moves them with the scene), and a
// head-locked HUD: the name of the contact under the gaze reticle and the colour bar of the contacts' feature.
import { menuEntries } from "../shared/actions.js";
import { drawColourBar } from "../shared/colourbar.js";
import { contactAt3d, shaftLabels } from "../shared/geometry.js";
import { apply, reprojectionMatrix } from "../shared/reproject.js";

export const HUD_HALF = 0.6; // the HUD texture spans ±0.6 in tangent round each lens's axis
const HUD_PX = 512;

/** Shaft names for each eye of a frame message: {text, x, y} in video pixels (from its top-left corner). */
export function labelPlacements(meta, groups) {
  const out = [];
  for (const view of meta?.views ?? []) {
    for (const label of shaftLabels(view, groups)) out.push({ text: label.text, x: view.x + label.col, y: view.y + label.row });
  }
  return out;
}

/** The contact under the gaze reticle now (the left eye's axis, through the timewarp from the head pose of the
 * frame on screen to ``head``), within ``maxPx`` video pixels; null when none. */
export function reticleContact(meta, head, contacts, maxPx = 12) {
  const view = meta?.views?.[0];
  if (!view?.eye_mm || !view.tan_left_right_bottom_top) return null;
  const frustum = view.tan_left_right_bottom_top;
  const [l, r, b, t] = frustum;
  const m = reprojectionMatrix(meta.orientation, head, frustum);
  const src = apply(m, [-l / (r - l), -b / (t - b)]); // the reticle: tangent (0, 0) of the eye now
  if (!src) return null;
  return contactAt3d(view, contacts, src[0] * view.width, (1 - src[1]) * view.height, maxPx);
}

/** Where a head-frame tangent (x, y) falls on the HUD canvas (pixels from its top-left corner). */
export function hudPixel(x, y, size = HUD_PX) {
  return [(x / (2 * HUD_HALF) + 0.5) * size, (0.5 - y / (2 * HUD_HALF)) * size];
}

/** The ring menu's items round the reticle (tangent positions): the menu's entries (shared/actions.js) evenly
 * spaced on a ring of 0.2, clockwise from the top. */
export function menuItems(layers) {
  const items = menuEntries(layers);
  return items.map((item, k) => {
    const angle = Math.PI / 2 - (2 * Math.PI * k) / items.length; // clockwise from the top
    const at = [0.2 * Math.cos(angle), 0.2 * Math.sin(angle)].map((v) => Math.round(v * 1e6) / 1e6 + 0); // no -0
    return { ...item, at };
  });
}

export class Overlay {
  constructor() {
    this.labels = document.createElement("canvas");
    this.hud = document.createElement("canvas");
    this.hud.width = this.hud.height = HUD_PX;
    this.labelsKey = null;
    this.hudKey = null;
  }

  /** Redraw the shaft names for a new frame message; true when the picture changed. */
  drawLabels(meta, groups, videoWidth, videoHeight) {
    const placements = labelPlacements(meta, groups);
    const key = JSON.stringify([videoWidth, videoHeight, placements.map((p) => [p.text, Math.round(p.x), Math.round(p.y)])]);
    if (key === this.labelsKey) return false;
    this.labelsKey = key;
    const c = this.labels;
    if (c.width !== videoWidth || c.height !== videoHeight) Object.assign(c, { width: videoWidth, height: videoHeight });
    const ctx = c.getContext("2d");
    ctx.clearRect(0, 0, c.width, c.height);
    const px = Math.max(10, Math.round(videoHeight / 40));
    ctx.font = `600 ${px}px system-ui, sans-serif`;
    ctx.textBaseline = "bottom";
    ctx.lineWidth = Math.max(2, px / 4);
    ctx.strokeStyle = "rgba(0, 0, 0, 0.9)";
    ctx.fillStyle = "#e8f1ff";
    for (const p of placements) {
      ctx.strokeText(p.text, p.x + px / 3, p.y - px / 3);
      ctx.fillText(p.text, p.x + px / 3, p.y - px / 3);
    }
    return true;
  }

  /** Redraw the HUD: the reticle's contact (name, shaft, value) and, with a time cursor, the colour bar; true when
   * the picture changed. ``bar`` is {scales, title, subtitle} or null. */
  drawHud(contact, value, bar) {
    const key = JSON.stringify([contact?.name ?? null, value, bar ? [bar.title, bar.subtitle] : null]);
    if (key === this.hudKey) return false;
    this.hudKey = key;
    const ctx = this.hud.getContext("2d");
    ctx.clearRect(0, 0, HUD_PX, HUD_PX);
    if (contact) {
      const [x, y] = hudPixel(0.03, 0.02);
      const text = `${contact.name}${value !== null && value !== undefined ? ` · ${value.toFixed(1)}` : ""}`;
      ctx.font = "600 26px system-ui, sans-serif";
      ctx.textBaseline = "bottom";
      ctx.lineWidth = 5;
      ctx.strokeStyle = "rgba(0, 0, 0, 0.9)";
      ctx.strokeText(text, x, y);
      ctx.fillStyle = "#ffd54f";
      ctx.fillText(text, x, y);
    }
    if (bar) {
      const [x, top] = hudPixel(-0.52, -0.14); // lower left, its text running right within the HUD
      const [, bottom] = hudPixel(-0.52, -0.44);
      drawColourBar(ctx, bar.scales, { x, y: top, w: 16, h: bottom - top }, bar.title, bar.subtitle, 1.6);
    }
    return true;
  }
}
