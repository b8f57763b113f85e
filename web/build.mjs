// The front end's build: the review page's and the Rerun page's TypeScript (src/review/, src/rerun/) and the
// pages' resumable uploader (src/upload/, tus-js-client) bundled by esbuild into static/build/, and
// the npm build of three.js placed beside the plain-module pages (static/vendor/), which load it through an
// import map. Neither output is committed; the server embeds static/ when it is built.
import { copyFileSync, mkdirSync, existsSync } from "node:fs";
import { build } from "esbuild";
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

// The review page, and the page-wide Rerun viewer of a job.
for (const [entry, bundle] of [
  [join("review", "main.ts"), "review.js"],
  [join("rerun", "main.ts"), "rerun.js"],
  [join("upload", "main.ts"), "upload.js"],
]) {
  await build({
    entryPoints: [join(here, "src", entry)],
    bundle: true,
    format: "esm",
    target: "es2022",
    minify: true,
    sourcemap: "linked",
    outfile: join(here, "..", "static", "build", bundle),
    logLevel: "warning",
  });
  console.log(`${entry} bundled into static/build/${bundle}`);
}
