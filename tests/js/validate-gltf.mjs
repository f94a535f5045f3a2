// Validates a .glb with the Khronos glTF validator; prints its report as JSON.
// node validate-gltf.mjs MODULE_DIR FILE
import { readFileSync } from "node:fs";
import { createRequire } from "node:module";

const [moduleDir, file] = process.argv.slice(2);
const require = createRequire(moduleDir + "/");
const validator = require("gltf-validator");
const report = await validator.validateBytes(new Uint8Array(readFileSync(file)), {
  maxIssues: 100,
});
console.log(JSON.stringify(report));
