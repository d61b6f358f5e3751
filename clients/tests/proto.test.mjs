// The same schemas and example messages the Python tests check (proto/): valid accepted, invalid refused.
import assert from "node:assert/strict";
import { readdirSync, readFileSync } from "node:fs";
import { dirname, join } from "node:path";
import test from "node:test";
import { fileURLToPath } from "node:url";

import Ajv2020 from "ajv/dist/2020.js";

const root = join(dirname(fileURLToPath(import.meta.url)), "..", "..", "proto");
const schemas = join(root, "src", "stereotax_proto", "schemas");
const ajv = new Ajv2020({ allErrors: true, strict: false });
const validators = Object.fromEntries(
  readdirSync(schemas).map((f) => [f.replace(".json", ""), ajv.compile(JSON.parse(readFileSync(join(schemas, f))))]),
);

for (const kind of ["valid", "invalid"]) {
  for (const file of readdirSync(join(root, "examples", kind))) {
    test(`${kind}/${file}`, () => {
      const type = file.split("-")[0];
      assert.ok(type in validators, `no schema for ${type}`);
      const ok = validators[type](JSON.parse(readFileSync(join(root, "examples", kind, file))));
      assert.equal(ok, kind === "valid", JSON.stringify(validators[type].errors));
    });
  }
}

test("every message type has a schema", () => {
  assert.deepEqual(Object.keys(validators).sort(), ["control", "error", "frame", "pose", "state"]);
});
