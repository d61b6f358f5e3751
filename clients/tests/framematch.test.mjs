import assert from "node:assert/strict";
import { test } from "node:test";
import { FrameMatcher } from "../shared/framematch.js";

// Seeded LCG so the irregular frame times are the same every run.
function rng(seed) {
  let s = seed >>> 0;
  return () => ((s = (1664525 * s + 1013904223) >>> 0) / 2 ** 32);
}

function stream(n, seed, offset) {
  const r = rng(seed);
  let pts = 0;
  return Array.from({ length: n }, (_, i) => {
    pts += 1500 + Math.floor(r() * 900); // 60 fps paced, with jitter, as the server's clock gives
    return { meta: { type: "frame", frame: i, pts }, rtp: (pts + offset) % 2 ** 32 };
  });
}

test("finds the stream's offset after a few frames and then matches every frame", () => {
  const m = new FrameMatcher();
  const frames = stream(50, 1, 3_987_654_321); // the offset wraps past 2^32
  const matched = [];
  for (const { meta, rtp } of frames) {
    m.add(meta);
    matched.push(m.match(rtp)?.frame ?? null);
  }
  const first = matched.findIndex((f) => f !== null);
  assert.ok(first >= 1 && first <= 3, `first match at frame ${first}`);
  matched.slice(first).forEach((f, i) => assert.equal(f, first + i));
});

test("tolerates frame messages that arrive late or never (unreliable channel)", () => {
  const m = new FrameMatcher();
  const frames = stream(60, 2, 12345);
  const wrong = [];
  frames.forEach(({ meta, rtp }, i) => {
    if (i % 7 !== 3) m.add(meta); // every seventh message lost
    const got = m.match(rtp);
    if (got && got.frame !== i) wrong.push([i, got.frame]);
  });
  assert.deepEqual(wrong, []);
  assert.notEqual(m.offset, null);
});

test("never guesses from one frame, and starts again on a new stream", () => {
  const m = new FrameMatcher();
  m.add({ frame: 0, pts: 1000 });
  assert.equal(m.match(5000), null, "one frame alone fits any offset");
  const frames = stream(10, 3, 777);
  for (const { meta, rtp } of frames) {
    m.add(meta);
    m.match(rtp);
  }
  assert.equal(m.offset, 777);
  m.reset();
  assert.equal(m.offset, null);
  assert.equal(m.match(frames[5].rtp), null);
});

test("ignores messages without pts and non-numeric timestamps", () => {
  const m = new FrameMatcher();
  m.add({ frame: 0 });
  assert.equal(m.byPts.size, 0);
  assert.equal(m.match(undefined), null);
});
