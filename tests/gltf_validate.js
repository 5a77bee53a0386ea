#!/usr/bin/env node
// Validate one .glb / .gltf file with the Khronos glTF validator and print its
// JSON report on stdout.
//
//   node tests/gltf_validate.js FILE
//
// The validator npm package (`gltf-validator`) is found through NODE_PATH (the test
// suite sets it from $VBAKE_GLTF_VALIDATOR_DIR/node_modules). External resources are
// rejected: vbake writes self-contained files, so any external URI is a bug.
// Exit status: 0 when a report was printed (whatever it says), 3 when the validator
// module is missing, 1 when the file could not be read or validated.
'use strict';

const fs = require('fs');
const path = require('path');

let validator;
try {
    validator = require('gltf-validator');
} catch (e) {
    process.stderr.write('gltf_validate.js: cannot load gltf-validator: ' + e.message + '\n');
    process.exit(3);
}

const file = process.argv[2];
if (!file) {
    process.stderr.write('usage: node gltf_validate.js FILE\n');
    process.exit(1);
}

let bytes;
try {
    bytes = new Uint8Array(fs.readFileSync(file));
} catch (e) {
    process.stderr.write('gltf_validate.js: ' + e.message + '\n');
    process.exit(1);
}

validator.validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 0,               // unlimited
    writeTimestamp: false,
    externalResourceFunction: (uri) =>
        Promise.reject(new Error('external resource not allowed: ' + uri)),
}).then((report) => {
    report.validatorVersion = validator.version();
    process.stdout.write(JSON.stringify(report, null, 2) + '\n');
}, (err) => {
    process.stderr.write('gltf_validate.js: validation failed: ' + String(err) + '\n');
    process.exit(1);
});
