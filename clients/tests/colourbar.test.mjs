import assert from "node:assert/strict";
import { readFile } from "node:fs/promises";
import { test } from "node:test";
import { barTitle, cssStops, position } from "../shared/colourbar.js";

const scales = JSON.parse(await readFile(new URL("../shared/scales.json", import.meta.url)));

test("the colour bar draws the renderer's contact colormap over its range, with the field's threshold on it", () => {
  const stops = cssStops(scales.contacts);
  assert.equal(stops.length, scales.contacts.stops.length);
  assert.deepEqual(stops[0], [0, "rgb(69, 0, 84)"]); // viridis' dark purple at rest (0.27, 0, 0.33)
  assert.equal(stops.at(-1)[0], 1);
  assert.deepEqual(scales.contacts.range, [0, 4]);
  assert.equal(position(scales.contacts, scales.activity.range[0]), 1.5 / 4);
  assert.equal(position(scales.contacts, 9), 1);
  assert.equal(position(scales.contacts, -1), 0);
});

test("the bar's title says the mean the renderer takes of the feature", () => {
  assert.equal(barTitle("high-gamma power", scales), "high-gamma power (z, 1 s mean)");
});
