// One streaming session in the browser: create it, connect over WebRTC (one receive-only video track and the
// 'pose' and 'control' data channels, as proto/ describes), reconnect when the connection drops, and tell which
// frame message belongs to the frame on screen. Events: 'status', 'state', 'error', 'frame' (a frame message),
// 'displayed' ({meta, displayedAt, latencyMs, controlLatencyMs}).
import { ApiError } from "./api.js";
import { FrameMatcher } from "./framematch.js";
import { ended } from "./presentation.js";

const GATHER_TIMEOUT_MS = 3000; // the service answers once, without trickle ICE: wait for our candidates
const CANDIDATES_QUIET_MS = 300;
const CONTROL_INTERVAL_MS = 40; // coalesced controls: at most 25 sends a second (the service allows 50)
const RECONNECT_MS = [500, 1000, 2000, 4000, 8000];

export class StreamClient extends EventTarget {
  constructor(api, { caseId, client, width, height, video }) {
    super();
    Object.assign(this, { api, caseId, client, width, height, video });
    this.session = null;
    this.pc = null;
    this.matcher = new FrameMatcher();
    this.controlSeq = 0;
    this.poseSeq = 0;
    this.pending = new Map(); // coalescing key → control fields, sent on the next tick
    this.controlSentAt = new Map(); // seq → performance.now() at sending
    this.stopped = false;
    this.attempt = 0;
    this.lastDisplayedAck = -1;
    this.lastDisplayedPose = -1;
    this.timer = setInterval(() => this.flush(), CONTROL_INTERVAL_MS);
  }

  status(state, message = "") {
    this.state = state;
    this.dispatchEvent(new CustomEvent("status", { detail: { state, message } }));
  }

  /** Create the session (unless resuming one) and connect. */
  async start(session = null) {
    const made = session ?? (await this.api.call("POST", "/api/v1/sessions", {
      case_id: this.caseId, client: this.client, width: this.width, height: this.height,
    }));
    if (this.stopped) {
      // Stopped while the session was being made (the user picked another case): it is nobody's now.
      if (!session) await this.api.call("DELETE", `/api/v1/sessions/${made.session_id}`).catch(() => {});
      return null;
    }
    this.session = made;
    await this.connect();
    return this.session;
  }

  async connect() {
    if (this.stopped) return;
    if (!this.session) return this.start(); // the last session expired and a new one could not be made then
    this.status("connecting", "connecting the video stream…");
    this.closePeer();
    this.matcher.reset();
    const pc = new RTCPeerConnection({ iceServers: this.session.ice_servers ?? [] });
    this.pc = pc;
    pc.addTransceiver("video", { direction: "recvonly" });
    this.poseChannel = pc.createDataChannel("pose", { ordered: false, maxRetransmits: 0 });
    this.controlChannel = pc.createDataChannel("control");
    this.poseChannel.onmessage = (e) => this.onFrameMessage(e.data);
    this.controlChannel.onmessage = (e) => this.onControlMessage(e.data);
    this.controlChannel.onopen = () => this.flush();
    // The service closed this connection (restarted, or the session was taken over): connect again.
    this.controlChannel.onclose = () => pc === this.pc && this.reconnectSoon("the stream was closed by the service");
    pc.ontrack = (e) => {
      this.video.srcObject = e.streams[0] ?? new MediaStream([e.track]);
      this.video.play().catch(() => {});
      this.watchFrames();
    };
    pc.onconnectionstatechange = () => {
      if (pc !== this.pc) return;
      if (pc.connectionState === "connected") {
        this.attempt = 0;
        this.status("streaming", "");
      } else if (pc.connectionState === "failed" || pc.connectionState === "disconnected") {
        this.reconnectSoon(`the stream dropped (${pc.connectionState})`);
      }
    };
    await pc.setLocalDescription(await pc.createOffer());
    await new Promise((resolve) => {
      if (pc.iceGatheringState === "complete") return resolve();
      pc.addEventListener("icegatheringstatechange", () => pc.iceGatheringState === "complete" && resolve());
      // Host candidates come at once; 'complete' can lag by seconds. Go on once candidates stop coming.
      let quiet = null;
      pc.addEventListener("icecandidate", () => {
        clearTimeout(quiet);
        quiet = setTimeout(resolve, CANDIDATES_QUIET_MS);
      });
      setTimeout(resolve, GATHER_TIMEOUT_MS);
    });
    let answer;
    try {
      answer = await this.api.call("POST", `/api/v1/sessions/${this.session.session_id}/offer`,
        { sdp: pc.localDescription.sdp, type: "offer" }, { "X-Session-Secret": this.session.secret });
    } catch (exc) {
      if (exc instanceof ApiError && exc.status === 404 && !this.stopped) {
        this.session = null; // expired: a new session (the view starts afresh)
        return this.start();
      }
      throw exc;
    }
    if (pc !== this.pc || this.stopped) return;
    await pc.setRemoteDescription(answer);
  }

  reconnectSoon(why) {
    if (this.stopped || this.reconnecting) return;
    const delay = RECONNECT_MS[Math.min(this.attempt, RECONNECT_MS.length - 1)];
    this.attempt += 1;
    this.reconnecting = true;
    this.status("reconnecting", `${why}; reconnecting in ${(delay / 1000).toFixed(1)} s…`);
    setTimeout(async () => {
      this.reconnecting = false;
      if (this.stopped) return;
      try {
        await this.connect();
      } catch (exc) {
        if (exc instanceof ApiError && (exc.status === 401 || exc.status === 403)) {
          this.status("failed", exc.message);
          return;
        }
        this.reconnectSoon(exc.message);
      }
    }, delay);
  }

  onFrameMessage(data) {
    const meta = parsed(data);
    if (meta?.type !== "frame") return;
    this.matcher.add(meta);
    this.lastMeta = meta;
    this.dispatchEvent(new CustomEvent("frame", { detail: meta }));
  }

  onControlMessage(data) {
    const message = parsed(data);
    if (message?.type === "state") {
      this.controls = message.controls;
      this.presentation = message.presentation ?? null;
      if (ended(message)) this.end();
      this.dispatchEvent(new CustomEvent("state", { detail: message }));
    } else if (message?.type === "error") {
      this.dispatchEvent(new CustomEvent("error", { detail: message }));
    }
  }

  /** Follow the frames the video element presents, matched to their frame messages. */
  watchFrames() {
    const video = this.video;
    if (this.watching || !("requestVideoFrameCallback" in video)) return;
    this.watching = true;
    const onFrame = (now, md) => {
      if (this.stopped) return; // a stopped client's video element no longer belongs to it
      const matched = this.matcher.match(md.rtpTimestamp);
      // Until the RTP offset is known (or where a browser gives no rtpTimestamp), the newest frame message is the
      // best guess for the picture; it is never used to measure latency.
      const meta = matched ?? (this.matcher.offset === null ? this.lastMeta ?? null : null);
      // The callback runs as the frame is handed to the compositor. Chromium's expectedDisplayTime for WebRTC video
      // can lie before the frame even arrived (seen headless), so the callback time is the displayed time.
      const displayedAt = now;
      let latencyMs = null;
      let controlLatencyMs = null;
      if (matched) {
        // Only a frame showing a newer pose (or control) than the last one on screen measures latency: an idle
        // keyframe carries the pose of long ago.
        if (matched.pose_seq > this.lastDisplayedPose && matched.pose_t_ms > 0) latencyMs = displayedAt - matched.pose_t_ms;
        this.lastDisplayedPose = Math.max(this.lastDisplayedPose, matched.pose_seq);
        if (matched.ack > this.lastDisplayedAck) {
          const sent = this.controlSentAt.get(matched.ack);
          if (sent !== undefined) controlLatencyMs = displayedAt - sent;
          this.lastDisplayedAck = matched.ack;
        }
      }
      this.dispatchEvent(new CustomEvent("displayed", { detail: { meta, displayedAt, latencyMs, controlLatencyMs, md } }));
      video.requestVideoFrameCallback(onFrame);
    };
    video.requestVideoFrameCallback(onFrame);
  }

  /**
   * Change the view. Controls with the same key (default: the op, plus the layer index) are coalesced: a drag
   * sends its latest value at most every 40 ms. Returns nothing; the 'state' event says what was applied.
   */
  control(fields, key = fields.op + (fields.index ?? "")) {
    this.pending.set(key, { ...(this.pending.get(key) ?? {}), ...fields });
  }

  flush() {
    if (!this.pending.size || this.controlChannel?.readyState !== "open") return;
    for (const fields of this.pending.values()) {
      const seq = this.controlSeq++;
      this.controlSentAt.set(seq, performance.now());
      if (this.controlSentAt.size > 500) this.controlSentAt.delete(this.controlSentAt.keys().next().value);
      this.controlChannel.send(JSON.stringify({ type: "control", seq, ...fields }));
    }
    this.pending.clear();
  }

  /** Send the head pose now (Cardboard: every animation frame; a headset: every XR frame, with its eyes).
   * Returns the message sent, or null. */
  pose(orientation, position = null, eyes = null) {
    if (this.poseChannel?.readyState !== "open") return null;
    const message = { type: "pose", seq: this.poseSeq++, t_ms: performance.now(), orientation };
    if (position) message.position_mm = position;
    if (eyes) message.eyes = eyes;
    this.poseChannel.send(JSON.stringify(message));
    return message;
  }

  closePeer() {
    if (this.pc) {
      const pc = this.pc;
      this.pc = null;
      pc.onconnectionstatechange = null;
      pc.close();
    }
  }

  /** The followed presentation ended: the service closes the stream and forgets the session; no reconnecting. */
  end() {
    this.stopped = true;
    this.session = null;
    clearInterval(this.timer);
    this.closePeer();
    this.status("ended", "The presentation has ended.");
  }

  /** Close the connection and the session (also on page hide: the DELETE is sent with keepalive). */
  async stop() {
    this.stopped = true;
    clearInterval(this.timer);
    this.closePeer();
    if (this.session) {
      const id = this.session.session_id;
      this.session = null;
      await this.api.call("DELETE", `/api/v1/sessions/${id}`).catch(() => {});
    }
  }
}

/** A data-channel message as an object, or null when it is not JSON (the service only sends JSON). */
function parsed(data) {
  try {
    return JSON.parse(data);
  } catch {
    return null;
  }
}
