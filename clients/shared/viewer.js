// Cardboard v2 viewer geometry: where each lens sits over the phone screen, so a screen pixel can be turned into
// the direction the eye sees it in (tangent space, through lens distortion.js).

export const CARDBOARD_V2_VIEWER = {
  interLensMm: 63.9, // distance between the lens centres
  screenToLensMm: 39.3, // the screen's distance from the lenses
  trayToLensMm: 35.0, // lens centres above the phone's bottom edge (the tray)
  bezelMm: 3.5, // phone body below the screen's first pixel row
};

/** Lens centre of an eye (0 left, 1 right) in screen pixels from the bottom-left corner (GL window coordinates). */
export function lensCentrePx(eye, widthPx, heightPx, pxPerMm, viewer = CARDBOARD_V2_VIEWER) {
  const x = widthPx / 2 + (eye === 0 ? -1 : 1) * (viewer.interLensMm / 2) * pxPerMm;
  const y = Math.min(heightPx / 2, (viewer.trayToLensMm - viewer.bezelMm) * pxPerMm);
  return [x, y];
}

/** Tangent-space position on the screen (before the lens) of a window pixel, relative to an eye's lens centre. */
export function screenTangent([px, py], centre, pxPerMm, viewer = CARDBOARD_V2_VIEWER) {
  const k = 1 / (pxPerMm * viewer.screenToLensMm);
  return [(px - centre[0]) * k, (py - centre[1]) * k];
}

/** Screen density: pixels per millimetre of a screen `screenMm` wide showing `widthPx` pixels. */
export function pxPerMm(widthPx, screenMm) {
  if (!(screenMm > 0)) throw new RangeError(`screen width must be positive, got ${screenMm}`);
  return widthPx / screenMm;
}

/** The stream's size: the one asked (the page's `size`, 1280 × 640 by default), never more pixels across or down
 * than the panel shows (device pixels, landscape), both even: a phone's panel gets what it can show, not more. */
export function streamSize([width, height], panelWidth, panelHeight) {
  const even = (v) => Math.max(32, Math.floor(v / 2) * 2);
  const wide = Math.max(panelWidth, panelHeight);
  const tall = Math.min(panelWidth, panelHeight);
  if (!(wide > 0 && tall > 0)) return [even(width), even(height)];
  const k = Math.min(1, wide / width, tall / height);
  return [even(width * k), even(height * k)];
}
