// Workspace geometry the clients need without rendering anything: the case's world box, where a pixel of a planar
// view lies, where a contact appears in it, and the workstation 3D camera's screen axes (the render service's
// OrbitCamera, written again here so a drag pans along the screen).

const DEG = Math.PI / 180;

/** World (RAS mm) box [min, max] of every volume of a case record, from each volume's affine and shape. */
export function caseExtent(caseRecord) {
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  for (const vol of caseRecord.volumes ?? []) {
    const [nx, ny, nz] = vol.shape;
    for (const i of [0, nx - 1]) for (const j of [0, ny - 1]) for (const k of [0, nz - 1]) {
      const a = vol.affine;
      for (let r = 0; r < 3; r++) {
        const w = a[r][0] * i + a[r][1] * j + a[r][2] * k + a[r][3];
        lo[r] = Math.min(lo[r], w);
        hi[r] = Math.max(hi[r], w);
      }
    }
  }
  if (!Number.isFinite(lo[0])) throw new RangeError("the case has no volumes");
  return [lo, hi];
}

export const centre = ([lo, hi]) => lo.map((v, i) => (v + hi[i]) / 2);

/** The finest voxel spacing of the case (mm): one slice step for the wheel. */
export function finestSpacing(caseRecord) {
  const all = (caseRecord.volumes ?? []).flatMap((v) => v.spacing_mm ?? []);
  return all.length ? Math.min(...all) : 1;
}

/** World position of view pixel (col, row), both measured from the top-left corner of the view (pixel units). */
export function viewPixelToWorld(view, col, row) {
  const c = col - 0.5; // top_left_mm is the centre of the top-left pixel
  const r = row - 0.5;
  return [0, 1, 2].map((i) => view.top_left_mm[i] + c * view.right_mm[i] - r * view.up_mm[i]);
}

/** Where a world point falls in a planar view: {col, row, depth} with depth its distance (mm) from the plane. */
export function worldToViewPixel(view, world) {
  const d = [0, 1, 2].map((i) => world[i] - view.top_left_mm[i]);
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const rr = dot(view.right_mm, view.right_mm);
  const uu = dot(view.up_mm, view.up_mm);
  const col = dot(d, view.right_mm) / rr + 0.5;
  const row = -dot(d, view.up_mm) / uu + 0.5;
  const n = cross(view.right_mm, view.up_mm);
  const depth = Math.abs(dot(d, n)) / Math.hypot(...n);
  return { col, row, depth };
}

/** Where a world point appears in a 3D (or eye) view: {col, row} in view pixels from its top-left corner and
 * ``depth`` along the view's forward axis (mm), from the frame message's eye position, axes and frustum; null
 * behind the eye or for a view without them. */
export function projectInEye(view, world) {
  if (!view.eye_mm || !view.eye_axes || !view.tan_left_right_bottom_top) return null;
  const v = [0, 1, 2].map((i) => world[i] - view.eye_mm[i]);
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const [right, up, forward] = view.eye_axes;
  const depth = dot(v, forward);
  if (depth <= 0) return null;
  const [l, r, b, t] = view.tan_left_right_bottom_top;
  const x = dot(v, right) / depth;
  const y = dot(v, up) / depth;
  return { col: ((x - l) / (r - l)) * view.width, row: ((t - y) / (t - b)) * view.height, depth };
}

/** Each shaft's name where it enters (its highest-numbered contact, the one nearest the skull on sEEG shafts), as
 * {text, col, row} in a 3D view; grids and strips are named at their first contact. */
export function shaftLabels(view, groups) {
  const out = [];
  for (const { group, contacts } of groups) {
    const placed = contacts.filter((c) => c.position_mm);
    const entry = placed[placed.length - 1];
    const p = entry && projectInEye(view, entry.position_mm);
    if (p && p.col >= 0 && p.col < view.width && p.row >= 0 && p.row < view.height) out.push({ text: group, ...p });
  }
  return out;
}

/** Nearest contact to a 3D view pixel within ``maxPx`` (the nearest to the eye when several), or null. */
export function contactAt3d(view, contacts, col, row, maxPx = 8) {
  let best = null;
  let bestKey = Infinity;
  for (const c of contacts) {
    const p = c.position_mm && projectInEye(view, c.position_mm);
    if (!p) continue;
    const d = Math.hypot(p.col - col, p.row - row);
    if (d <= maxPx && d + p.depth * 1e-6 < bestKey) {
      best = c;
      bestKey = d + p.depth * 1e-6;
    }
  }
  return best;
}

/** The axis a planar view's slices step along (world). */
export function sliceNormal(viewName) {
  return { axial: [0, 0, 1], coronal: [0, 1, 0], sagittal: [1, 0, 0] }[viewName] ?? null;
}

export function cross(a, b) {
  return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
}

/** Screen right and up (world unit vectors) of the workstation 3D view at an azimuth and elevation (degrees). */
export function orbitBasis(azimuthDeg, elevationDeg) {
  const az = azimuthDeg * DEG;
  const el = elevationDeg * DEG;
  const offset = [-Math.sin(az) * Math.cos(el), Math.cos(az) * Math.cos(el), Math.sin(el)];
  const forward = offset.map((v) => -v);
  const worldUp = Math.abs(el) < 89.9 * DEG ? [0, 0, 1] : [0, 1, 0];
  const r = cross(forward, worldUp);
  const n = Math.hypot(...r);
  const right = r.map((v) => v / n);
  return { right, up: cross(right, forward), forward };
}

/** Nearest contact to a view pixel within `maxPx` pixels and `slabMm` of the plane, or null. */
export function contactAt(view, contacts, col, row, maxPx = 8, slabMm = 2) {
  let best = null;
  let bestD = maxPx;
  for (const c of contacts) {
    if (!c.position_mm) continue;
    const p = worldToViewPixel(view, c.position_mm);
    if (p.depth > slabMm) continue;
    const d = Math.hypot(p.col - col, p.row - row);
    if (d <= bestD) {
      best = c;
      bestD = d;
    }
  }
  return best;
}

/** Contacts of a case record's recordings and contact sets (3D Slicer markups) grouped by shaft (BIDS group, else
 * the name's letters), in order. */
export function shafts(caseRecord) {
  const groups = new Map();
  for (const rec of [...(caseRecord.ieeg ?? []), ...(caseRecord.contacts ?? [])]) {
    for (const e of rec.electrodes ?? []) {
      const group = e.group || (e.name.match(/^[A-Za-z']+/)?.[0] ?? e.name);
      if (!groups.has(group)) groups.set(group, []);
      groups.get(group).push({ ...e, group, recording: rec.id });
    }
  }
  const natural = (a, b) => a.name.localeCompare(b.name, undefined, { numeric: true });
  return [...groups.entries()]
    .sort(([a], [b]) => a.localeCompare(b, undefined, { numeric: true }))
    .map(([group, contacts]) => ({ group, contacts: contacts.sort(natural) }));
}
