// The pages' side of presentations: which controls a follower sends, when a state says the presentation ended, and
// what a refused join tells the user (the codes are the service's).
import assert from "node:assert/strict";
import { test } from "node:test";
import { ApiError } from "../shared/api.js";
import { FOLLOWER_OPS, ended, joinError } from "../shared/presentation.js";

test("a follower sends only controls that change its own view", () => {
  for (const op of ["orbit", "layout", "recenter", "keyframe", "follow", "place"]) assert.ok(FOLLOWER_OPS.has(op), op);
  for (const op of ["cursor", "render", "layer", "crop", "time", "convention", "select"]) assert.ok(!FOLLOWER_OPS.has(op), op);
});

test("only a follower's state with ended: true ends it", () => {
  assert.equal(ended({ presentation: { id: "p_12345678", role: "follower", ended: true } }), true);
  assert.equal(ended({ presentation: { id: "p_12345678", role: "follower" } }), false);
  assert.equal(ended({ presentation: { id: "p_12345678", role: "presenter", ended: true } }), false);
  assert.equal(ended({}), false);
});

test("a refused join is said in words, by the service's code", () => {
  assert.match(joinError(new ApiError(404, "join_code_invalid", "x")), /wrong or has expired/);
  assert.match(joinError(new ApiError(410, "presentation_ended", "x")), /ended/);
  assert.match(joinError(new ApiError(409, "presentation_full", "x")), /full/);
  assert.match(joinError(new ApiError(429, "rate_limited", "x")), /wait a minute/);
  assert.match(joinError(new Error("offline")), /offline/);
});
