// Writes the official foxglove.* JSON schema text that limbd embeds in its recordings,
// verbatim from the @foxglove/schemas npm package (version pinned in package.json), into
// protocol/schemas/foxglove/. Why generated, not hand-written: Foxglove's JSON-schema reader
// understands only the subset its own schemas use; the official text is the one it is built for.
//   node tools/foxglove_check/export_schemas.mjs          # write
//   node tools/foxglove_check/export_schemas.mjs --check  # exit 1 if the shipped text differs
import { readFileSync, writeFileSync } from "node:fs";
import { createRequire } from "node:module";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const require = createRequire(import.meta.url);
const schemas = require("@foxglove/schemas/jsonschema");
const version = require("@foxglove/schemas/package.json").version;
const out = join(here, "..", "..", "protocol", "schemas", "foxglove");
const NAMES = ["FrameTransforms", "SceneUpdate", "Log"];
const check = process.argv.includes("--check");
let bad = 0;
for (const name of NAMES) {
  const text = JSON.stringify(schemas[name], null, 2) + "\n";
  const path = join(out, `${name}.json`);
  if (check) {
    let have = "";
    try { have = readFileSync(path, "utf8"); } catch { /* missing */ }
    if (have !== text) { console.error(`${path}: differs from @foxglove/schemas ${version}`); bad += 1; }
  } else {
    writeFileSync(path, text);
  }
}
console.log(`${check ? "checked" : "wrote"} ${NAMES.length} schemas from @foxglove/schemas ${version}`);
process.exit(bad ? 1 : 0);
