// Validate glTF / GLB files with the Khronos glTF-Validator (npm package gltf-validator).
//   NODE_PATH=.tools/node_modules node scripts/validate_gltf.js FILE...
// Prints one JSON report per file (one line each); exit status 1 when any file has errors.
"use strict";
const fs = require("fs");
const path = require("path");
const validator = require("gltf-validator");

async function main(files) {
  let failed = false;
  for (const file of files) {
    const bytes = new Uint8Array(fs.readFileSync(file));
    const report = await validator.validateBytes(bytes, {
      uri: path.basename(file),
      maxIssues: 100,
      // GLBs from the export are self-contained; an external reference is itself a problem.
      externalResourceFunction: (uri) => Promise.reject(new Error(`external resource ${uri}`)),
    });
    report.file = file;
    if (report.issues.numErrors > 0) failed = true;
    process.stdout.write(JSON.stringify(report) + "\n");
  }
  process.exit(failed ? 1 : 0);
}

main(process.argv.slice(2)).catch((err) => { console.error(String(err)); process.exit(2); });
