// Presentations in the pages: joining one with its code (the follower's own token and session come back), which
// controls a follower may send, and the presenter's invitation (code, link, QR code).
import { Api, ApiError, saveToken } from "./api.js";

/** The controls a follower sends: they change only its own view (the service refuses the others). */
export const FOLLOWER_OPS = new Set(["orbit", "layout", "recenter", "keyframe", "follow", "place"]);

/** The join code in this page's #join=… (then removed from the address bar), or null. */
export function takeJoinCode() {
  const params = new URLSearchParams(location.hash.slice(1));
  const code = params.get("join");
  if (!code) return null;
  params.delete("join");
  const rest = params.toString();
  history.replaceState(null, "", location.pathname + location.search + (rest ? `#${rest}` : ""));
  return code;
}

/** Join with the code alone: { api, session, caseId, presentationId }; an ApiError says why not. */
export async function joinPresentation(code, client, width, height) {
  const joined = await new Api("").call("POST", "/api/v1/presentations/join", { code, client, width, height });
  saveToken(joined.token);
  return { api: new Api(joined.token), session: joined.session, caseId: joined.case_id, presentationId: joined.presentation_id };
}

/** A stereo page's start screen for a follower (Cardboard, headset): the code joined, the case `picker` hidden and
 * `status` saying how it went; then `button` offers `label` and calls `enter(caseId)`. The joined presentation
 * (see joinPresentation), or null when the join was refused. */
export async function joinOnStartScreen(code, client, [width, height], { picker, button, label, status, enter }) {
  picker.closest("label").hidden = true;
  status("Joining the presentation…");
  let joined;
  try {
    joined = await joinPresentation(code, client, width, height);
  } catch (exc) {
    status(joinError(exc));
    return null;
  }
  button.textContent = label;
  button.disabled = false;
  button.onclick = () => enter(joined.caseId);
  status("Joined: you will see what the presenter shows, and look around yourself.");
  return joined;
}

/** Why a join failed, in words for the page. */
export function joinError(exc) {
  if (!(exc instanceof ApiError)) return `Could not join: ${exc.message}`;
  if (exc.code === "join_code_invalid") return "That code is wrong or has expired. Ask the presenter for a new one.";
  if (exc.code === "presentation_ended") return "That presentation has ended.";
  if (exc.code === "presentation_full") return "That presentation is full.";
  if (exc.code === "rate_limited") return "Too many attempts: wait a minute, then try again.";
  return `Could not join: ${exc.message}`;
}

/** A new invitation for the presenter's session: { code, link, qr (an image URL), expiresAt }. */
export async function invite(api, sessionId) {
  const made = await api.call("POST", `/api/v1/sessions/${sessionId}/invitations`, {});
  return { code: made.code, link: location.origin + made.join_path, qr: `data:image/svg+xml;base64,${btoa(made.qr_svg)}`,
    expiresAt: made.expires_at, presentationId: made.presentation_id };
}

/** Whether a state message says the followed presentation has ended. */
export function ended(state) {
  return state?.presentation?.role === "follower" && state.presentation.ended === true;
}
