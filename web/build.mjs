// Puts the npm build of three.js beside the pages (static/vendor/, not committed): the pages are plain ES modules
// and load it through an import map, so no bundler is needed.
import { copyFileSync, mkdirSync, existsSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const out = join(here, "..", "static", "vendor");
mkdirSync(out, { recursive: true });
const files = [
  ["three/build/three.module.js", "three.module.js"],
  ["three/build/three.core.js", "three.core.js"],
  ["three/examples/jsm/controls/OrbitControls.js", "OrbitControls.js"],
  ["three/LICENSE", "three.LICENSE"],
];
for (const [from, to] of files) {
  const path = join(here, "node_modules", from);
  if (!existsSync(path)) {
    if (from.endsWith("three.core.js")) continue; // older builds are one file
    throw new Error(`${path} is missing: run npm ci in web/ first`);
  }
  copyFileSync(path, join(out, to));
}
console.log(`three.js copied to ${out}`);
