// The first page in a real headless Chromium: a person creates a project, a subject and a session, uploads a
// file, verifies it, and watches the job finish live. Starts the real `carina` binary ($CARINA_BIN).

import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { mkdtempSync, existsSync, readFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { apiWithToken, carinaBin, carinaCli, chromiumPath, launchChromium, startCarina, tearDown } from "./harness.mjs";

let server;
let base;
let browser;
let dataDir;
// The administrator the tests act as: logged in on the pages, with an API token for setting up through the API.
const ADMIN = "tester";
const PASSWORD = "correct horse battery staple";
let cli;
let api;
let post;

// A page in a browser of its own, logged in as the administrator through the log-in route.
async function loggedInPage(options = { viewport: { width: 1300, height: 850 } }) {
  const context = await browser.newContext(options);
  const response = await context.request.post(`${base}/api/v1/login`, { data: { name: ADMIN, password: PASSWORD } });
  assert.ok(response.ok(), `log-in: ${response.status()}`);
  return context.newPage();
}

before(async () => {
  assert.ok(existsSync(carinaBin), `no carina binary at ${carinaBin}: run cargo build first`);
  assert.ok(existsSync(chromiumPath), `no Chromium at ${chromiumPath}: apt-get install chromium`);
  dataDir = mkdtempSync(join(tmpdir(), "carina-browser-"));
  ({ server, base } = await startCarina("serve", dataDir));
  cli = carinaCli(dataDir);
  cli(["user", "add", ADMIN, "--admin", "--password-stdin"], `${PASSWORD}\n`);
  const token = cli(["token", "add", ADMIN, "browser tests", "--write"]).split("\n").find((l) => l.startsWith("carina_"));
  ({ api, post } = apiWithToken(base, token));
  browser = await launchChromium();
});

after(() => tearDown({ browser, server, dataDir }));

test("a person curates a session and verifies an upload, following the job live", async () => {
  const page = await loggedInPage();
  const errors = [];
  page.on("pageerror", (e) => errors.push(e.message));
  // A page the Content-Security-Policy blocks logs the refusal as a console error.
  page.on("console", (m) => { if (m.type() === "error" && /Content Security Policy|Refused to/.test(m.text())) errors.push(m.text()); });
  await page.goto(`${base}/`);
  await page.getByText("ready", { exact: true }).waitFor();

  await page.fill("#new-project input[name=name]", "Browser study");
  await page.click("#new-project button");
  await page.getByText("Browser study", { exact: true }).click();
  await page.fill("#new-subject input[name=label]", "B-01");
  await page.click("#new-subject button");
  await page.getByText("B-01", { exact: true }).click();
  await page.fill("#new-session input[name=label]", "first bronchoscopy");
  await page.fill("#new-session input[name=acquired_on]", "2026-11-30");
  await page.click("#new-session button");
  await page.getByText("first bronchoscopy", { exact: true }).click();
  await page.getByText("acquired on 2026-11-30").waitFor();

  // A real Aurora recording, read and checked by the server when it is uploaded as a tracking log.
  const content = readFileSync(new URL("../../../shared/data/em/ndi/NDIdata_snakeravenTest_2_2_21.csv", import.meta.url));
  await page.setInputFiles("#upload input[type=file]", { name: "tip-sensor.csv", mimeType: "text/csv", buffer: content });
  await page.selectOption("#upload select[name=kind]", "tracking_log");
  await page.click("#upload button");
  const row = page.locator("#assets tbody tr", { hasText: "tip-sensor.csv" });
  await row.waitFor();
  assert.match(await row.innerText(), /tracking_log/);
  assert.match(await row.innerText(), /44\.5 KiB/);

  // Bytes that are no tracking log are refused, and the person is told why.
  await page.setInputFiles("#upload input[type=file]", { name: "noise.csv", mimeType: "text/csv", buffer: Buffer.alloc(4096, 7) });
  await page.selectOption("#upload select[name=kind]", "tracking_log");
  await page.click("#upload button");
  await page.locator("#error", { hasText: "noise.csv" }).waitFor();

  await row.locator("input[type=checkbox]").check();
  await page.click("#verify");
  const job = page.locator("#jobs tbody tr", { hasText: "verify-assets" }).first();
  await job.locator(".state-succeeded").waitFor({ timeout: 20000 });
  assert.match(await job.innerText(), /100%/);
  // The job's report arrives as a new asset without reloading the page.
  await page.locator("#assets tbody tr", { hasText: "verify-assets-report.json" }).waitFor();
  await job.getByText("log").click();
  await page.getByText(/tip-sensor\.csv: intact/).waitFor();

  // The EM track is plotted.
  await row.getByText("view").click();
  await page.locator("#track-legend", { hasText: "sensor a (6-DoF, 156/158 valid)" }).waitFor();

  // A CT volume: scroll through its slices.
  const ct = readFileSync(new URL("../../../shared/data/ct/totalseg_example_ct_sm.nii.gz", import.meta.url));
  await page.setInputFiles("#upload input[type=file]", { name: "abdomen.nii.gz", mimeType: "application/gzip", buffer: ct });
  await page.selectOption("#upload select[name=kind]", "ct_volume");
  await page.click("#upload button");
  const ctRow = page.locator("#assets tbody tr", { hasText: "abdomen.nii.gz" });
  await ctRow.getByText("view").click();
  await page.locator("#ct-index", { hasText: "slice 16 of 30" }).waitFor();
  await page.locator("#ct-controls input[name=index]").fill("3");
  await page.locator("#ct-index", { hasText: "slice 4 of 30" }).waitFor();
  await page.selectOption("#ct-controls select[name=plane]", "coronal");
  await page.locator("#ct-index", { hasText: "of 101" }).waitFor();
  const size = await page.locator("#ct-image").evaluate((img) => [img.naturalWidth, img.naturalHeight]);
  assert.deepEqual(size, [122, 30]);

  // A bronchoscope video: step through its frames, deinterlaced.
  const clip = join(dataDir, "clip.mp4");
  execFileSync("ffmpeg", ["-v", "error", "-f", "lavfi", "-i", "testsrc2=size=720x576:rate=25", "-frames:v", "12",
    "-c:v", "libx264", "-flags", "+ildct+ilme", "-x264-params", "tff=1", "-pix_fmt", "yuv420p", clip]);
  await page.setInputFiles("#upload input[type=file]", { name: "scope.mp4", mimeType: "video/mp4", buffer: readFileSync(clip) });
  await page.selectOption("#upload select[name=kind]", "video");
  await page.click("#upload button");
  await page.locator("#assets tbody tr", { hasText: "scope.mp4" }).getByText("view").click();
  await page.locator("#video-title", { hasText: "12 frames · interlaced" }).waitFor();
  await page.locator("#video-index", { hasText: "frame 1 of 12" }).waitFor();
  await page.locator("#video-controls input[name=frame]").fill("5");
  await page.locator("#video-index", { hasText: "frame 6 of 12 · t = 0.200 s" }).waitFor();
  await page.selectOption("#video-controls select[name=mode]", "top_field");
  await page.locator("#video-image").evaluate((img) => img.decode());
  assert.deepEqual(await page.locator("#video-image").evaluate((img) => [img.naturalWidth, img.naturalHeight]), [720, 576]);

  await page.screenshot({ path: join(tmpdir(), "carina-first-page.png"), fullPage: true });
  assert.deepEqual(errors, []);
});

test("the API page renders the OpenAPI document", async () => {
  const page = await browser.newPage();
  await page.goto(`${base}/api.html`);
  await page.locator(".op summary", { hasText: "/api/v1/sessions/{id}/assets" }).first().waitFor();
  const text = await page.locator("#version").innerText();
  assert.match(text, /OpenAPI 3\.1/);
});

test("a bad request shows the server's problem detail to the person", async () => {
  const page = await loggedInPage();
  await page.goto(`${base}/`);
  await page.fill("#new-project input[name=name]", "Browser study");
  await page.click("#new-project button");
  await page.fill("#new-project input[name=name]", "Browser study");
  await page.click("#new-project button");
  await page.locator("#error", { hasText: "already exists (conflict)" }).waitFor();
});

test("the airway model opens in 3-D and its breathing slider deforms the mesh", async () => {
  // A small model in the files' own format: an octahedron whose first mode lifts its top vertex.
  const vertices = [[0, 0, 10], [10, 0, 0], [0, 10, 0], [-10, 0, 0], [0, -10, 0], [0, 0, -10]];
  const triangles = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1], [5, 2, 1], [5, 3, 2], [5, 4, 3], [5, 1, 4]];
  const floats = [...vertices.flat(), ...new Array(18).fill(0), ...vertices.flatMap((v, i) => (i === 0 ? [0, 0, 1] : [0, 0, 0]))];
  const bin = Buffer.alloc(4 * floats.length + 4 * 24);
  floats.forEach((x, i) => bin.writeFloatLE(x, 4 * i));
  triangles.flat().forEach((x, i) => bin.writeUInt32LE(x, 4 * floats.length + 4 * i));
  const model = {
    format: "carina-shape-model", version: 1, phases: [{}, {}], points: 6, explained: [0.97, 0.03],
    deformation: { file: "deformation.bin", vertices: 6, triangles: 8, modes: 1, b_sd: [2.0] },
  };
  const project = await post("/projects", { name: "Model study" });
  const subject = await post(`/projects/${project.id}/subjects`, { label: "M-01" });
  const session = await post(`/subjects/${subject.id}/sessions`, { label: "phases" });
  for (const [name, body] of [["deformation.bin", bin], ["shape_model.json", Buffer.from(JSON.stringify(model))]]) {
    const query = new URLSearchParams({ kind: "shape_model", file_name: name });
    const response = await api(`/sessions/${session.id}/assets?${query}`, { method: "POST", headers: { "content-type": "application/octet-stream" }, body });
    assert.ok(response.ok, `${name}: ${response.status}`);
  }

  const page = await loggedInPage();
  const errors = [];
  page.on("pageerror", (e) => errors.push(e.message));
  // A page the Content-Security-Policy blocks logs the refusal as a console error.
  page.on("console", (m) => { if (m.type() === "error" && /Content Security Policy|Refused to/.test(m.text())) errors.push(m.text()); });
  await page.goto(`${base}/`);
  await page.getByText("Model study", { exact: true }).click();
  await page.getByText("M-01", { exact: true }).click();
  await page.getByText("phases", { exact: true }).click();
  // The session opens on its model.
  await page.locator("#airway-viewer h3", { hasText: "Airway motion model (2 phases, 6 points)" }).waitFor();
  await page.locator("#airway-viewer .b1-value", { hasText: "mode 1 explains 97.0 %" }).waitFor();
  assert.deepEqual(await page.evaluate(() => window.carinaAirwayView.vertexAt(0)), [0, 0, 10]);
  await page.locator("#airway-controls input[name=b1]").fill("4");
  await page.locator("#airway-viewer .b1-value", { hasText: "b₁ = 4.0 (2.00 σ)" }).waitFor();
  assert.deepEqual(await page.evaluate(() => window.carinaAirwayView.vertexAt(0)), [0, 0, 14]);
  assert.deepEqual(await page.evaluate(() => window.carinaAirwayView.vertexAt(1)), [10, 0, 0]);
  // Something was drawn: the canvas is not all background.
  const drawn = await page.locator("#airway-canvas").evaluate((canvas) => {
    const gl = canvas.getContext("webgl2") || canvas.getContext("webgl");
    const pixels = new Uint8Array(canvas.width * canvas.height * 4);
    gl.readPixels(0, 0, canvas.width, canvas.height, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
    let lit = 0;
    for (let i = 0; i < pixels.length; i += 4) if (pixels[i] > 60) lit++;
    return lit;
  });
  assert.ok(drawn > 500, `only ${drawn} pixels drawn`);
  assert.deepEqual(errors, []);
});

test("two people editing a session's notes: the second is told of the first's edit, not silently overwritten", async () => {
  const project = await post("/projects", { name: "Notes study" });
  const subject = await post(`/projects/${project.id}/subjects`, { label: "N-01" });
  const session = await post(`/subjects/${subject.id}/sessions`, { label: "notes" });
  const open = async () => {
    const page = await loggedInPage();
    await page.goto(`${base}/`);
    await page.getByText("Notes study", { exact: true }).click();
    await page.getByText("N-01", { exact: true }).click();
    await page.getByText("notes", { exact: true }).click();
    await page.locator("#session-notes input").waitFor();
    return page;
  };
  const first = await open();
  const second = await open();
  await first.fill("#session-notes input", "airway bleeding at RB2");
  await first.click("#session-notes button");
  await first.getByText("saved", { exact: true }).waitFor();
  await second.fill("#session-notes input", "no complications");
  await second.click("#session-notes button");
  await second.getByText(/Someone changed these notes meanwhile/).waitFor();
  const kept = await (await api(`/sessions/${session.id}`)).json();
  assert.equal(kept.description, "airway bleeding at RB2", "the first edit is not lost");
  assert.equal(await second.inputValue("#session-notes input"), "no complications", "the second person's text is kept");
  await second.click("#session-notes button");
  await second.getByText("saved", { exact: true }).waitFor();
  const replaced = await (await api(`/sessions/${session.id}`)).json();
  assert.equal(replaced.description, "no complications");
  await first.close();
  await second.close();
});

test("a person logs in on the log-in page, sees their name, and logs out", async () => {
  cli(["user", "add", "dr.lee", "--password-stdin"], "correct horse battery\n");
  const page = await browser.newPage({ viewport: { width: 1300, height: 850 } });
  const errors = [];
  page.on("pageerror", (e) => errors.push(e.message));
  page.on("console", (m) => { if (m.type() === "error" && /Content Security Policy|Refused to/.test(m.text())) errors.push(m.text()); });
  // Nothing shows before a log-in: the first page sends the person to the log-in page, and back after it.
  await page.goto(`${base}/`);
  await page.waitForURL(/login\.html\?next=/);
  await page.fill("#login input[name=name]", "dr.lee");
  await page.fill("#login input[name=password]", "not the password");
  await page.click("#login button");
  await page.getByText("the name or the password is wrong").waitFor();
  assert.equal(await page.inputValue("#login input[name=password]"), "", "a wrong password is cleared");
  await page.fill("#login input[name=password]", "correct horse battery");
  await page.click("#login button");
  await page.waitForURL(`${base}/`);
  await page.locator("#who", { hasText: "dr.lee" }).waitFor();
  const cookies = await page.context().cookies();
  const session = cookies.find((c) => c.name === "carina_session");
  assert.ok(session && session.httpOnly && session.sameSite === "Strict", JSON.stringify(cookies));
  // The page sends the session's CSRF token with its changes: without it this would be refused.
  await page.fill("#new-project input[name=name]", "Logged-in study");
  await page.click("#new-project button");
  await page.getByText("Logged-in study", { exact: true }).waitFor();
  const listed = await (await api("/projects?limit=500")).json();
  assert.equal(listed.items.find((p) => p.name === "Logged-in study").created_by, "dr.lee");
  await page.screenshot({ path: join(tmpdir(), "carina-logged-in.png") });
  await page.getByRole("button", { name: "log out" }).click();
  await page.waitForURL(/login\.html/);
  await page.goto(`${base}/`);
  await page.waitForURL(/login\.html/);
  assert.deepEqual(errors, []);
  await page.close();
});

test("a one-time log-in link opens the first page in one step, and only once", async () => {
  const printed = cli(["user", "link", ADMIN]);
  const ticket = printed.match(/login\.html#ticket=([A-Za-z0-9_-]+)/);
  assert.ok(ticket, printed);
  const link = `${base}/login.html#ticket=${ticket[1]}`;
  const context = await browser.newContext({ viewport: { width: 1300, height: 850 } });
  const page = await context.newPage();
  await page.goto(link);
  await page.waitForURL(`${base}/`);
  await page.locator("#who", { hasText: ADMIN }).waitFor();
  await page.getByText("ready", { exact: true }).waitFor();
  // The ticket is spent: in another browser the same link only explains itself.
  const other = await (await browser.newContext()).newPage();
  await other.goto(link);
  await other.getByText(/works once and for ten minutes/).waitFor();
  assert.match(other.url(), /login\.html$/, "the ticket is taken out of the address");
  await context.close();
});

test("an administrator adds a person and gives them a role; the viewer sees the project and may not change it", async () => {
  const page = await loggedInPage();
  const errors = [];
  page.on("pageerror", (e) => errors.push(e.message));
  page.on("console", (m) => { if (m.type() === "error" && /Content Security Policy|Refused to/.test(m.text())) errors.push(m.text()); });
  await page.goto(`${base}/people.html`);
  await page.fill("#new-person input[name=name]", "dr.kim");
  await page.fill("#new-person input[name=password]", "a long enough secret");
  await page.click("#new-person button");
  await page.locator("#people tbody tr[data-name='dr.kim']").waitFor();
  // Their own token, shown once, then revoked.
  await page.fill("#new-token input[name=name]", "export script");
  await page.click("#new-token button");
  // The secret shows once the server has answered.
  await page.locator("#issued-secret", { hasText: "carina_" }).waitFor();
  assert.match(await page.locator("#issued-secret").innerText(), /^carina_[A-Za-z0-9_-]{43}$/);
  const tokenRow = page.locator("#tokens tbody tr[data-name='export script']");
  assert.match(await tokenRow.innerText(), /read only/);
  await page.screenshot({ path: join(tmpdir(), "carina-people.png"), fullPage: true });
  await tokenRow.getByRole("button", { name: "revoke" }).click();
  await tokenRow.getByText(/revoked/).waitFor();

  await post("/projects", { name: "Shared study" });
  await page.goto(`${base}/`);
  await page.getByText("Shared study", { exact: true }).click();
  await page.locator("#members tbody tr[data-user='tester']").waitFor();
  await page.selectOption("#add-member select[name=user]", { label: "dr.kim" });
  await page.selectOption("#add-member select[name=role]", "viewer");
  await page.click("#add-member button");
  await page.locator("#members tbody tr[data-user='dr.kim']").waitFor();
  await page.screenshot({ path: join(tmpdir(), "carina-members.png"), fullPage: true });

  const kim = await (await browser.newContext({ viewport: { width: 1300, height: 850 } })).newPage();
  await kim.goto(`${base}/`);
  await kim.waitForURL(/login\.html/);
  await kim.fill("#login input[name=name]", "dr.kim");
  await kim.fill("#login input[name=password]", "a long enough secret");
  await kim.click("#login button");
  await kim.waitForURL(`${base}/`);
  await kim.getByText("Shared study", { exact: true }).click();
  await kim.getByText("Your role here: viewer.").waitFor();
  assert.equal(await kim.locator("#add-member").isHidden(), true, "a viewer is not offered to manage members");
  assert.equal(await kim.locator("#members select").count(), 0);
  await kim.fill("#new-subject input[name=label]", "K-01");
  await kim.click("#new-subject button");
  await kim.locator("#error", { hasText: "needs the role curator" }).waitFor();
  // Projects they are not in are not listed to them.
  assert.equal(await kim.getByText("Model study", { exact: true }).count(), 0);
  assert.deepEqual(errors, []);
});
