// Copies the browser files the dashboard uses from node_modules into the API's static folder, where they are
// committed: the API serves them itself, so it needs neither npm nor a CDN at run time.
import { mkdirSync, readFileSync, writeFileSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const vendor = join(here, "..", "..", "services", "api", "src", "vrx_api", "dashboard", "static", "vendor");
const files = [
  ["three/build/three.module.min.js", "three.module.min.js"],
  ["three/examples/jsm/controls/OrbitControls.js", "OrbitControls.js"],
  ["three/LICENSE", "three.LICENSE"],
];
mkdirSync(vendor, { recursive: true });
for (const [from, to] of files) {
  const source = readFileSync(join(here, "node_modules", from), "utf8");
  // The controls import the bare name 'three': point it at the copy beside them (no import map needed).
  writeFileSync(join(vendor, to), source.replace(/from 'three';/g, "from './three.module.min.js';"));
  console.log(`${from} -> ${join(vendor, to)}`);
}
