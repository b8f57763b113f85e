// A resumable upload from a real browser with tus-js-client (npm's, the client labs script uploads with): a
// logged-in page sends a file in chunks, is cut off half-way, and a new upload picks up at the server's offset
// from the upload's URL; the asset that results holds the file byte for byte. Starts the real `carina` binary.

import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { createHash } from "node:crypto";
import { mkdtempSync, existsSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { createRequire } from "node:module";
import { apiWithToken, carinaBin, carinaCli, chromiumPath, launchChromium, startCarina, tearDown } from "./harness.mjs";

const require = createRequire(import.meta.url);
const tusBundle = require.resolve("tus-js-client/dist/tus.min.js");

let server;
let base;
let browser;
let dataDir;
const ADMIN = "curator";
const PASSWORD = "correct horse battery staple";
let api;
let post;

before(async () => {
  assert.ok(existsSync(carinaBin), `no carina binary at ${carinaBin}: run cargo build first`);
  assert.ok(existsSync(chromiumPath), `no Chromium at ${chromiumPath}: apt-get install chromium`);
  dataDir = mkdtempSync(join(tmpdir(), "carina-tus-"));
  ({ server, base } = await startCarina("serve", dataDir));
  const cli = carinaCli(dataDir);
  cli(["user", "add", ADMIN, "--admin", "--password-stdin"], `${PASSWORD}\n`);
  const token = cli(["token", "add", ADMIN, "browser tests", "--write"]).split("\n").find((l) => l.startsWith("carina_"));
  ({ api, post } = apiWithToken(base, token));
  browser = await launchChromium();
});

after(() => tearDown({ browser, server, dataDir }));

test("tus-js-client uploads a file, is cut off half-way, and resumes where the server stands", async () => {
  const project = await post("/projects", { name: "Resumable" });
  const subject = await post(`/projects/${project.id}/subjects`, { label: "R-01" });
  const session = await post(`/subjects/${subject.id}/sessions`, { label: "video day" });

  // The client library is put into carina's own page, so the page's CSP is set aside for this context only.
  const context = await browser.newContext({ bypassCSP: true });
  const login = await context.request.post(`${base}/api/v1/login`, { data: { name: ADMIN, password: PASSWORD } });
  assert.ok(login.ok(), `log-in: ${login.status()}`);
  const page = await context.newPage();
  await page.goto(`${base}/`);
  await page.addScriptTag({ path: tusBundle });
  const patches = [];
  page.on("request", (r) => {
    if (r.method() === "PATCH") patches.push(Number(r.headers()["upload-offset"]));
  });

  // 1 MiB of a seeded pattern, sent 128 KiB at a time, given up after its fourth chunk.
  const size = 1 << 20;
  const cut = await page.evaluate(async ({ sessionId, size }) => {
    const bytes = new Uint8Array(size);
    let x = 12345;
    for (let i = 0; i < size; i++) { x = (x * 1103515245 + 12345) >>> 0; bytes[i] = x >>> 24; }
    window.file = new File([bytes], "endoscope-run.bin", { type: "application/octet-stream" });
    const me = await (await fetch("/api/v1/me")).json();
    window.options = {
      endpoint: `/api/v1/sessions/${sessionId}/uploads`,
      chunkSize: 128 * 1024,
      retryDelays: [],
      storeFingerprintForResuming: false,
      metadata: { filename: "endoscope-run.bin", kind: "other", filetype: "application/octet-stream" },
      headers: { "x-csrf-token": me.csrf_token },
    };
    return new Promise((resolve, reject) => {
      let chunks = 0;
      const upload = new window.tus.Upload(window.file, {
        ...window.options,
        onError: reject,
        onChunkComplete: () => {
          chunks += 1;
          if (chunks === 4) upload.abort().then(() => resolve(upload.url));
        },
        onSuccess: () => reject(new Error("the upload should have been cut off")),
      });
      upload.start();
    });
  }, { sessionId: session.id, size });

  assert.match(cut, new RegExp(`/api/v1/sessions/${session.id}/uploads/`));
  // The request cut off may still be settling on the server: what it kept counts once it has.
  const path = new URL(cut, base).pathname.replace("/api/v1", "");
  const offset = async () => {
    const head = await api(path, { method: "HEAD", headers: { "tus-resumable": "1.0.0" } });
    assert.equal(head.status, 200);
    assert.equal(Number(head.headers.get("upload-length")), size);
    return Number(head.headers.get("upload-offset"));
  };
  const pause = () => new Promise((r) => setTimeout(r, 250));
  await pause();
  let stood = await offset();
  for (;;) {
    await pause();
    const again = await offset();
    if (again === stood) break;
    stood = again;
  }
  assert.ok(stood >= 4 * 128 * 1024 && stood < size, `the server kept the four chunks and no more than it got: ${stood}`);

  const patchesBefore = patches.length;
  const resumed = await page.evaluate((url) => new Promise((resolve, reject) => {
    const upload = new window.tus.Upload(window.file, {
      ...window.options,
      uploadUrl: url,
      onError: reject,
      onSuccess: () => resolve(upload.url),
    });
    upload.start();
  }), cut);
  assert.equal(resumed, cut, "the same upload, resumed");
  assert.equal(patches[patchesBefore], stood, "the resumed upload's first PATCH starts at the server's offset");
  assert.equal(patches.length - patchesBefore, Math.ceil((size - stood) / (128 * 1024)), "only the rest was sent");

  const status = await (await api(path)).json();
  assert.ok(status.asset_id, JSON.stringify(status));
  const content = Buffer.from(await (await api(`/assets/${status.asset_id}/content`)).arrayBuffer());
  const expected = await page.evaluate(async () => Array.from(new Uint8Array(await window.file.arrayBuffer())));
  assert.equal(content.length, size);
  assert.equal(createHash("sha256").update(content).digest("hex"), createHash("sha256").update(Buffer.from(expected)).digest("hex"));
  await context.close();
});

test("the first page's upload loses a request, and goes on from the server's offset", async () => {
  const project = await post("/projects", { name: "Page uploads" });
  const subject = await post(`/projects/${project.id}/subjects`, { label: "P-01" });
  const session = await post(`/subjects/${subject.id}/sessions`, { label: "long video" });
  const context = await browser.newContext();
  const login = await context.request.post(`${base}/api/v1/login`, { data: { name: ADMIN, password: PASSWORD } });
  assert.ok(login.ok());
  const page = await context.newPage();
  const errors = [];
  page.on("pageerror", (e) => errors.push(e.message));
  // The second chunk's request is dropped before it reaches the server, as a flaky network would.
  const seen = [];
  let dropped = false;
  await page.route("**/api/v1/sessions/*/uploads/*", async (route) => {
    const request = route.request();
    const offset = request.headers()["upload-offset"];
    seen.push(`${request.method()} ${offset ?? ""}`.trim());
    if (request.method() === "PATCH" && !dropped && Number(offset) > 0) {
      dropped = true;
      await route.abort("connectionreset");
      return;
    }
    await route.continue();
  });
  await page.goto(`${base}/`);
  await page.getByText("Page uploads", { exact: true }).click();
  await page.getByText("P-01", { exact: true }).click();
  await page.getByText("long video", { exact: true }).click();
  const size = 20 * 1024 * 1024;
  const content = Buffer.alloc(size);
  for (let i = 0; i < size; i += 4) content.writeUInt32LE((i * 2654435761) >>> 0, i);
  await page.setInputFiles("#upload input[type=file]", { name: "long-run.bin", mimeType: "application/octet-stream", buffer: content });
  await page.selectOption("#upload select[name=kind]", "other");
  await page.click("#upload button");
  await page.getByText("stored long-run.bin").waitFor({ timeout: 60000 });
  const chunk = 8 * 1024 * 1024;
  const drop = seen.indexOf(`PATCH ${chunk}`);
  assert.ok(drop > 0, seen.join(", "));
  assert.deepEqual(seen.slice(drop + 1), ["HEAD", `PATCH ${chunk}`, `PATCH ${2 * chunk}`], seen.join(", "));
  const assets = await (await api(`/sessions/${session.id}/assets`)).json();
  const stored = assets.items.find((a) => a.file_name === "long-run.bin");
  assert.equal(stored.size_bytes, size);
  assert.equal(stored.sha256, createHash("sha256").update(content).digest("hex"));
  assert.deepEqual(errors, []);
  await context.close();
});
