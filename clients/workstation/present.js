// Presenting from the workstation: a join code, its link and QR code for followers, who follows, and the end. The
// follower's side (joined with a code) is in app.js: the presenter drives, the follower's camera may wander and
// come back with "Follow presenter".
import { invite } from "../shared/presentation.js";

const $ = (id) => document.getElementById(id);
const POLL_MS = 2000;

export class PresentPanel {
  /** actions: api() → the signed-in Api; session() → the stream's session or null; flash(text). */
  constructor(actions) {
    this.actions = actions;
    this.root = $("present");
    this.invitation = null;
    $("present-button").onclick = () => this.open();
    $("present-close").onclick = () => this.close();
    $("present-new").onclick = () => this.newCode();
    $("present-end").onclick = () => this.end();
    this.root.addEventListener("keydown", (e) => { if (e.key === "Escape") this.close(); });
  }

  async open() {
    if (!this.actions.session()) return this.actions.flash("Open a case first: a presentation shares its view.");
    this.root.hidden = false;
    if (!this.invitation || this.invitation.expiresAt * 1000 < Date.now()) await this.newCode();
    this.poll();
  }

  close() {
    this.root.hidden = true;
    clearTimeout(this.timer);
  }

  async newCode() {
    const session = this.actions.session();
    try {
      this.invitation = await invite(this.actions.api(), session.session_id);
    } catch (exc) {
      this.close();
      return this.actions.flash(`No presentation: ${exc.message}`);
    }
    const inv = this.invitation;
    $("present-code").textContent = inv.code;
    $("present-link").textContent = `${location.origin}/join`;
    $("present-qr").src = inv.qr;
    const until = new Date(inv.expiresAt * 1000).toLocaleTimeString([], { hour: "2-digit", minute: "2-digit" });
    $("present-expiry").textContent = `The code admits followers until ${until}; those who joined stay.`;
    $("present-button").textContent = "Presenting";
    $("present-button").classList.add("on");
  }

  async poll() {
    clearTimeout(this.timer);
    if (this.root.hidden || !this.invitation) return;
    const session = this.actions.session();
    try {
      const status = await this.actions.api().get(`/api/v1/sessions/${session.session_id}/presentation`);
      const n = status.followers.length;
      const kinds = status.followers.map((f) => (f.client === "cardboard" ? "Cardboard" : "screen"));
      $("present-followers").textContent = n
        ? `${n} following (${kinds.join(", ")}) · at most ${status.max_followers}`
        : "Nobody follows yet.";
    } catch (exc) {
      $("present-followers").textContent = `Followers unknown: ${exc.message}`;
    }
    this.timer = setTimeout(() => this.poll(), POLL_MS);
  }

  async end() {
    const session = this.actions.session();
    try {
      await this.actions.api().call("DELETE", `/api/v1/sessions/${session.session_id}/presentation`);
    } catch (exc) {
      return this.actions.flash(`The presentation could not be ended: ${exc.message}`);
    }
    this.invitation = null;
    this.close();
    $("present-button").textContent = "Present";
    $("present-button").classList.remove("on");
    this.actions.flash("Presentation ended: every follower's view has closed.");
  }
}
