// The contacts' feature values over a recording (the case service's decimated overview), as both clients read them.

export const FEATURES = { hg_power: "high-gamma power", line_length: "line length" };

/** The overview of one feature of a recording at about ``points`` time buckets, or null when it has none. */
export async function loadOverview(api, caseId, rec, feature, points) {
  if (!rec || !(rec.features?.names ?? []).includes(feature)) return null;
  try {
    return await api.get(`/api/v1/cases/${caseId}/ieeg/${rec.id}/features?feature=${feature}&max_points=${points}`);
  } catch {
    return null;
  }
}

/** A contact's feature value at time ``t`` (the mean over its channels), or null. */
export function featureValue(overview, contact, t) {
  if (!overview || t === null || t === undefined || !overview.step_s) return null;
  const bucket = Math.floor((t - overview.start_s) / overview.step_s);
  const picked = (contact.channels ?? [contact.name])
    .map((name) => overview.channels.indexOf(name)).filter((i) => i >= 0)
    .map((i) => overview.values[i][bucket]).filter((v) => Number.isFinite(v));
  return picked.length ? picked.reduce((a, b) => a + b, 0) / picked.length : null;
}
