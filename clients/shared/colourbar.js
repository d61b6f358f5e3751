// The colour bar of the contacts' feature values (and the activity field's threshold on it), drawn by the clients
// over the video: the scales come from scales.json, which the render service's colormap tables generate.

let scalesPromise = null;

/** The colour scales (contacts, activity), fetched once from the served clients folder. */
export function loadScales() {
  scalesPromise ??= fetch(new URL("./scales.json", import.meta.url)).then((r) => (r.ok ? r.json() : null)).catch(() => null);
  return scalesPromise;
}

/** The bar's title: the feature, its unit and the mean the renderer takes of it (scales.json's value_window_s). */
export function barTitle(featureName, scales) {
  return `${featureName} (z, ${scales.value_window_s} s mean)`;
}

/** A scale's control points as canvas gradient stops: [[offset 0…1, "rgb(r, g, b)"], …]. */
export function cssStops(scale) {
  return scale.stops.map(([at, r, g, b]) => [at, `rgb(${Math.round(r * 255)}, ${Math.round(g * 255)}, ${Math.round(b * 255)})`]);
}

/** Where a value sits on a scale's bar, 0 (bottom) … 1 (top), clamped. */
export function position(scale, value) {
  const [lo, hi] = scale.range;
  return hi > lo ? Math.min(1, Math.max(0, (value - lo) / (hi - lo))) : 0;
}

/** Draw the bar in the box (x, y, w, h: the gradient), its end values, a title and a line under it, and a tick for
 * the activity field's threshold when ``activity`` is given. */
export function drawColourBar(ctx, scales, box, title, subtitle, dpr, activity = true) {
  const { x, y, w, h } = box;
  const contacts = scales.contacts;
  const gradient = ctx.createLinearGradient(0, y + h, 0, y);
  for (const [at, colour] of cssStops(contacts)) gradient.addColorStop(at, colour);
  ctx.save();
  ctx.fillStyle = "rgba(0, 0, 0, 0.55)";
  ctx.fillRect(x - 6 * dpr, y - 34 * dpr, w + 62 * dpr, h + 42 * dpr);
  ctx.fillStyle = gradient;
  ctx.fillRect(x, y, w, h);
  ctx.fillStyle = "#e8f1ff";
  ctx.font = `${Math.round(11 * dpr)}px system-ui, sans-serif`;
  ctx.textAlign = "left";
  ctx.textBaseline = "middle";
  ctx.fillText(`${contacts.range[1]}`, x + w + 4 * dpr, y);
  ctx.fillText(`${contacts.range[0]}`, x + w + 4 * dpr, y + h);
  if (activity && scales.activity) {
    const ty = y + h - position(contacts, scales.activity.range[0]) * h;
    ctx.fillRect(x - 3 * dpr, ty, w + 6 * dpr, Math.max(1, dpr));
    ctx.fillText(`${scales.activity.range[0]} field`, x + w + 4 * dpr, ty);
  }
  ctx.textBaseline = "bottom";
  ctx.fillText(title, x - 2 * dpr, y - 18 * dpr);
  ctx.fillStyle = "#8d98a5";
  ctx.fillText(subtitle, x - 2 * dpr, y - 4 * dpr);
  ctx.restore();
}
