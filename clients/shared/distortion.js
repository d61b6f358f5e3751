// Cardboard lens distortion in tangent space: a point at radius r (tangent units from the lens centre) is seen at
// r·(1 + k1·r² + k2·r⁴). The viewer pre-distorts with the inverse so the lens undoes it.

export const CARDBOARD_V2 = { k1: 0.34, k2: 0.55 }; // the Cardboard v2 viewer profile's coefficients

export function distortRadius(r, { k1, k2 } = CARDBOARD_V2) {
  const r2 = r * r;
  return r * (1 + k1 * r2 + k2 * r2 * r2);
}

/** The radius whose distortion is `rd` (Newton's method; the distortion is monotonic for r ≥ 0). */
export function undistortRadius(rd, coefficients = CARDBOARD_V2) {
  const { k1, k2 } = coefficients;
  let r = rd;
  for (let i = 0; i < 20; i++) {
    const r2 = r * r;
    const f = r * (1 + k1 * r2 + k2 * r2 * r2) - rd;
    const df = 1 + 3 * k1 * r2 + 5 * k2 * r2 * r2;
    const step = f / df;
    r -= step;
    if (Math.abs(step) < 1e-15) break;
  }
  return r;
}

export function distort([x, y], coefficients = CARDBOARD_V2) {
  const r = Math.hypot(x, y);
  if (r === 0) return [0, 0];
  const k = distortRadius(r, coefficients) / r;
  return [x * k, y * k];
}

export function undistort([x, y], coefficients = CARDBOARD_V2) {
  const r = Math.hypot(x, y);
  if (r === 0) return [0, 0];
  const k = undistortRadius(r, coefficients) / r;
  return [x * k, y * k];
}
