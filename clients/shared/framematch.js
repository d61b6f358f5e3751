// Which frame message describes the video frame on screen. A frame message carries the frame's pts (90 kHz); the
// browser reports the displayed frame's RTP timestamp (requestVideoFrameCallback), which is the pts plus a random
// offset fixed per stream, modulo 2^32. The offset is found by intersecting, frame after frame, the offsets that
// would map the displayed timestamp onto one of the announced frames; frame times are irregular (paced by poses and
// controls), so one offset is left after two or three frames.

const TWO32 = 2 ** 32;
const mod32 = (v) => ((v % TWO32) + TWO32) % TWO32;

export class FrameMatcher {
  constructor({ keep = 240, missesBeforeReset = 30 } = {}) {
    this.keep = keep;
    this.missesBeforeReset = missesBeforeReset;
    this.reset();
  }

  /** Forget everything: a new stream (reconnect) has a new offset. */
  reset() {
    this.byPts = new Map();
    this.offset = null;
    this.candidates = null;
    this.misses = 0;
    this.lastRtp = null;
  }

  /** A frame message arrived. */
  add(meta) {
    if (!Number.isInteger(meta?.pts)) return;
    this.byPts.set(mod32(meta.pts), meta);
    while (this.byPts.size > this.keep) this.byPts.delete(this.byPts.keys().next().value);
  }

  /** The frame message of the frame displayed with this RTP timestamp, or null while unknown. */
  match(rtpTimestamp) {
    if (!Number.isFinite(rtpTimestamp)) return null;
    if (this.offset !== null) {
      const meta = this.byPts.get(mod32(rtpTimestamp - this.offset));
      if (meta) {
        this.misses = 0;
        return meta;
      }
      if (++this.misses >= this.missesBeforeReset) this.reset();
      return null;
    }
    if (rtpTimestamp === this.lastRtp) return null; // the same frame again tells nothing new
    this.lastRtp = rtpTimestamp;
    const here = new Set();
    for (const pts of this.byPts.keys()) here.add(mod32(rtpTimestamp - pts));
    if (this.candidates !== null) {
      const kept = new Set([...this.candidates].filter((o) => here.has(o)));
      if (kept.size === 1) {
        this.offset = [...kept][0];
        this.candidates = null;
        return this.byPts.get(mod32(rtpTimestamp - this.offset)) ?? null;
      }
      // None left: a frame message was lost or late; start again from this frame.
      this.candidates = kept.size ? kept : here;
    } else {
      this.candidates = here;
    }
    return null;
  }
}
