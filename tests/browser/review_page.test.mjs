// The review page in a real headless Chromium, on what `carina demo` makes: its phantom (shortened to 16 frames
// beforehand, in the demo's own place), the motion model and the tracked video. A reviewer opens the tracked
// video from the first page, steps through it, turns the view and accepts the corrected roll, rejects a field
// with a reason, undoes and redoes; after a reload all of it is there; an edit from a second browser of the same
// reviewer meets the first one's (412) and shows it; a second rater's labels change the agreement figures.

import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { mkdtempSync, existsSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { carinaBin, launchChromium, startCarina, tearDown } from "./harness.mjs";
const shots = process.env.SCREENSHOTS_DIR || tmpdir();

let server;
let base;
let browser;
let dataDir;
let token;
let job;

const env = () => ({ ...process.env, CARINA_BIN: undefined, CARINA_DATA_DIR: dataDir, CARINA_LOG_FILTER: "warn" });
const cli = (args, input) => execFileSync(carinaBin, args, { input, env: env() }).toString();
const api = (path, options = {}) =>
  fetch(`${base}/api/v1${path}`, { ...options, headers: { ...(options.headers || {}), authorization: `Bearer ${token}` } });
const json = async (path, options) => {
  const response = await api(path, options);
  assert.ok(response.ok, `${path}: ${response.status} ${await response.clone().text()}`);
  return response.json();
};
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const wrap = (d) => {
  const w = ((d % 360) + 360) % 360;
  return w > 180 ? w - 360 : w;
};

// A browser of its own, logged in as the demo's reviewer through a one-time link, as the demo prints it.
async function demoPage() {
  const link = cli(["user", "link", "demo"]).split("\n").find((l) => l.includes("ticket="));
  const ticket = link.slice(link.indexOf("#ticket="));
  const context = await browser.newContext({ viewport: { width: 1600, height: 1000 } });
  const page = await context.newPage();
  const errors = [];
  page.on("pageerror", (e) => errors.push(e.message));
  page.on("console", (m) => {
    if (m.type() === "error" && /Content Security Policy|Refused to/.test(m.text())) errors.push(m.text());
  });
  await page.goto(`${base}/login.html${ticket}`);
  await page.waitForURL(`${base}/`);
  return { page, errors };
}

async function openReview(page, hash = "") {
  // A new document each time (a change of the hash alone would not load the page again).
  await page.goto("about:blank");
  await page.goto(`${base}/review.html?job=${job}${hash}`);
  await page.waitForFunction(() => document.body.dataset.ready, null, { timeout: 60000 });
  assert.equal(await page.evaluate(() => document.body.dataset.ready), "true", await page.textContent("#status"));
}

// The page has shown the field and roll asked for: both pictures are back.
const settled = (page, index, delta) =>
  page.waitForFunction(([i, d]) => document.body.dataset.settled === `${i}:${d.toFixed(2)}`, [index, delta], { timeout: 30000 });

before(async () => {
  assert.ok(existsSync(carinaBin), `no carina binary at ${carinaBin}: run cargo build first`);
  dataDir = mkdtempSync(join(tmpdir(), "carina-review-"));
  // The demo's phantom, short: `carina demo` finds it in its place and uses it.
  cli(["phantom", "--seed", "1", "--frames", "16", "--out", join(dataDir, "phantom", "demo-seed-1")]);
  ({ server, base } = await startCarina("demo", dataDir));
  token = cli(["token", "add", "demo", "review tests", "--write"]).split("\n").find((l) => l.startsWith("carina_"));
  // The demo builds the model, then tracks the video.
  const [project] = (await json("/projects")).items.filter((p) => p.name === "Phantom");
  const [subject] = (await json(`/projects/${project.id}/subjects`)).items;
  const [session] = (await json(`/subjects/${subject.id}/sessions`)).items;
  for (let waited = 0; ; waited += 1) {
    const jobs = (await json(`/jobs?session_id=${session.id}`)).items;
    const tracked = jobs.find((j) => j.kind === "track-video");
    assert.ok(!jobs.some((j) => j.state === "failed"), JSON.stringify(jobs.map((j) => [j.kind, j.error])));
    if (tracked?.state === "succeeded") {
      job = tracked.id;
      break;
    }
    assert.ok(waited < 600, "the demo did not track its video within 10 minutes");
    await sleep(1000);
  }
  browser = await launchChromium();
});

after(() => tearDown({ browser, server, dataDir }));

test("a reviewer corrects a roll, rejects a field, undoes and redoes, and finds it all after a reload", async () => {
  const { page, errors } = await demoPage();
  // The tracked video opens from the session's jobs.
  await page.getByText("Phantom", { exact: true }).click();
  await page.getByText("phantom-01", { exact: true }).click();
  await page.getByText("demo-seed-1", { exact: true }).click();
  await page.locator("#jobs tr", { hasText: "track-video" }).locator("a.review-link").click();
  await page.waitForFunction(() => document.body.dataset.ready, null, { timeout: 60000 });
  await settled(page, 0, 0);
  const poses = (await json(`/jobs/${job}/poses?mode=f&to=16`)).poses;
  assert.equal(poses.length, 32, "16 frames, two fields each");
  assert.match(await page.textContent("#where"), /frame 0 · top field/);

  // Step: the next field is the same frame's bottom field, then frame 1's top.
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("ArrowRight");
  await settled(page, 2, 0);
  assert.match(await page.textContent("#where"), /frame 1 · top field · 0\.040 s · field 3 of 32/);
  const videoSource = await page.locator("#video-field").getAttribute("data-source");
  assert.match(videoSource, /frames\/1\?mode=top_field/);

  // Turn the view: 1° three times, 10° once, then a drag of 20 px (half a degree each): 23° in all.
  for (const key of ["]", "]", "]", "}"]) await page.keyboard.press(key);
  const box = await page.locator("#virtual-stack").boundingBox();
  await page.mouse.move(box.x + 100, box.y + 100);
  await page.mouse.down();
  await page.mouse.move(box.x + 110, box.y + 100);
  await page.mouse.move(box.x + 120, box.y + 100);
  await page.mouse.up();
  await settled(page, 2, 23);
  const tracked = poses.find((p) => p.frame === 1 && p.field === "top");
  const corrected = wrap(tracked.roll_deg + 23);
  assert.ok(Math.abs(Number(await page.locator("#roll").getAttribute("data-roll")) - corrected) < 1e-3);
  assert.match(await page.locator("#virtual-view").getAttribute("data-source"), /roll=23\.00/);
  await page.keyboard.press("c");
  await page.locator("#status", { hasText: "saved: frame 1 corrected" }).waitFor();

  // The next field: reject it for blur (key 1), then undo (cleared) and redo (rejected again).
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("1");
  await page.keyboard.press("r");
  await page.locator("#status", { hasText: "saved: frame 1 rejected" }).waitFor();
  assert.equal(await page.locator("#label").getAttribute("data-verdict"), "reject");
  await page.keyboard.press("Control+z");
  await page.locator("#status", { hasText: "saved: undo on frame 1" }).waitFor();
  assert.equal(await page.locator("#label").getAttribute("data-verdict"), "");
  await page.keyboard.press("Control+Shift+z");
  await page.locator("#status", { hasText: "saved: redo on frame 1" }).waitFor();
  assert.equal(await page.locator("#label").getAttribute("data-verdict"), "reject");
  await page.screenshot({ path: join(shots, "carina-review-page.png"), fullPage: true });

  // After a reload, each field opens with its label; the corrected one at its corrected roll.
  await openReview(page, "#1/top");
  await settled(page, 2, 23);
  assert.match(await page.textContent("#label"), /^correct to [+−][\d.]+° · version 1$/);
  assert.ok(Math.abs(Number(await page.locator("#roll").getAttribute("data-roll")) - corrected) < 1e-3);
  await page.keyboard.press("ArrowRight");
  assert.match(await page.textContent("#label"), /^reject: blur · version 3$/);
  assert.match(await page.textContent("#progress"), /^2 of 32 fields labelled/);
  const stored = await json(`/jobs/${job}/labels?rater=demo`);
  const byField = Object.fromEntries(stored.map((l) => [`${l.frame}/${l.field}`, l]));
  assert.equal(byField["1/top"].verdict, "correct");
  assert.ok(Math.abs(byField["1/top"].roll_deg - corrected) < 1e-3);
  assert.deepEqual(byField["1/bottom"].reasons, ["blur"]);
  assert.deepEqual(errors, []);
});

test("an edit from a second browser meets the first one's, and the agreement follows a second rater", async () => {
  const first = await demoPage();
  const second = await demoPage();
  await openReview(first.page, "#3/top");
  await openReview(second.page, "#3/top");
  // The first accepts; the second, which has not seen that, rejects: the server refuses it and the page shows
  // the first one's label instead.
  await first.page.keyboard.press("a");
  await first.page.locator("#status", { hasText: "saved: frame 3 accepted" }).waitFor();
  await second.page.keyboard.press("2");
  await second.page.keyboard.press("r");
  await second.page.locator("#status[data-kind=conflict]", { hasText: "labelled elsewhere meanwhile (accept, version 1)" }).waitFor();
  assert.equal(await second.page.locator("#label").getAttribute("data-verdict"), "accept");
  const history = await json(`/jobs/${job}/labels/3/top/history`);
  assert.deepEqual(history.map((l) => [l.rater, l.version, l.verdict]), [["demo", 1, "accept"]]);

  // A second rater labels three of demo's fields: the agreement shows the pair, κ on accept or reject, and
  // their roll differences (8° and 4°: a mean of 6°).
  const before = await json(`/jobs/${job}/agreement`);
  assert.equal(before.pairs.length, 0);
  const [project] = (await json("/projects")).items.filter((p) => p.name === "Phantom");
  cli(["user", "add", "rev-b", "--password-stdin"], "a long enough password\n");
  const people = await json("/users");
  const revB = people.find((p) => p.name === "rev-b");
  await json(`/projects/${project.id}/members/${revB.id}`, {
    method: "PUT",
    headers: { "content-type": "application/json" },
    body: JSON.stringify({ role: "reviewer" }),
  });
  const revToken = cli(["token", "add", "rev-b", "review", "--write"]).split("\n").find((l) => l.startsWith("carina_"));
  const demoLabel = (await json(`/jobs/${job}/labels?rater=demo`)).find((l) => l.frame === 1 && l.field === "top");
  const tracked3 = (await json(`/jobs/${job}/poses?mode=f&from=3&to=4`)).poses.find((p) => p.field === "top");
  // rev-b: frame 1 top corrected 8° less than demo's correction, frame 1 bottom (which demo rejected) accepted,
  // frame 3 top (which demo accepted as tracked) corrected 4° less than the tracker.
  for (const [at, body] of [
    ["1/top", { verdict: "correct", roll_deg: wrap(demoLabel.roll_deg - 8) }],
    ["1/bottom", { verdict: "accept" }],
    ["3/top", { verdict: "correct", roll_deg: wrap(tracked3.roll_deg - 4) }],
  ]) {
    const labelled = await fetch(`${base}/api/v1/jobs/${job}/labels/${at}`, {
      method: "PUT",
      headers: { authorization: `Bearer ${revToken}`, "content-type": "application/json", "if-none-match": "*" },
      body: JSON.stringify({ mode: "f", ...body }),
    });
    assert.equal(labelled.status, 200, at);
  }
  await openReview(first.page, "#1/top");
  const pair = first.page.locator("#agreement tr", { hasText: "demo · rev-b" });
  await pair.waitFor({ timeout: 5000 }).catch(async (e) => {
    await first.page.screenshot({ path: join(shots, "carina-review-failed.png"), fullPage: true });
    throw e;
  });
  assert.match(await pair.textContent(), /κ 0\.00 over 3 fields.*roll demo − rev-b: \+6\.0° \(95 % .* n = 2\)/);
  assert.match(await first.page.textContent("#others"), /rev-b correct/);
  await first.page.screenshot({ path: join(shots, "carina-review-agreement.png"), fullPage: true });
  assert.deepEqual([...first.errors, ...second.errors], []);
});

test("the Rerun viewer loads the job's recording on the review page and its time follows the page's field", async () => {
  const { page, errors } = await demoPage();
  // What the viewer says, shown if it does not load.
  const said = [];
  page.on("console", (m) => said.push(`${m.type()}: ${m.text()}`));
  await openReview(page, "#4/top");
  await page.click("#rerun-open");
  const status = page.locator("#rerun-status");
  await page
    .waitForFunction(() => ["ready", "failed"].includes(document.querySelector("#rerun-status")?.dataset.state ?? ""), null, {
      timeout: 90000,
    })
    .catch(async (e) => {
      await page.screenshot({ path: join(shots, "carina-review-rerun-failed.png"), fullPage: true });
      throw new Error(`${e.message}: ${await status.textContent()}\n${said.slice(-40).join("\n")}`);
    });
  assert.equal(await status.getAttribute("data-state"), "ready", await status.textContent());
  assert.match(await status.textContent(), new RegExp(`recording ${job.slice(0, 8)} from /api/v1/jobs/${job}/recording\\.rrd`));
  // The viewer's time is the page's field: frame 4's top field, then the next one (its bottom).
  const timeIs = (value) =>
    page
      .waitForFunction((v) => document.querySelector("#rerun-status")?.dataset.time === String(v), value, { timeout: 30000 })
      .catch(async (e) => {
        await page.screenshot({ path: join(shots, "carina-review-rerun-failed.png"), fullPage: true });
        throw new Error(`${e.message}: the viewer's time is ${await status.getAttribute("data-time")}, not ${value}\n${said.slice(-15).join("\n")}`);
      });
  await timeIs(8);
  await page.keyboard.press("ArrowRight");
  await timeIs(9);
  await page.keyboard.press("ArrowRight");
  await timeIs(10);
  // Let it draw, then keep a picture of it.
  await sleep(1500);
  await page.screenshot({ path: join(shots, "carina-review-rerun.png"), fullPage: true });
  // The viewer's usage telemetry (to tel.rerun.io) is refused by carina's pages' policy, as meant.
  assert.deepEqual(errors.filter((e) => !e.includes("tel.rerun.io")), []);
});

test("a running tracking job is watched live in the Rerun viewer, from its own gRPC stream", async () => {
  // The demo's video tracked again: while the job runs, its record names the port it streams on.
  const tracked = await json(`/jobs/${job}`);
  const again = await json("/jobs", {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify({
      session_id: tracked.session_id,
      kind: "track-video",
      parameters: tracked.parameters,
      inputs: tracked.input_asset_ids,
    }),
  });
  let port = null;
  for (let waited = 0; !port; waited += 1) {
    const now = await json(`/jobs/${again.id}`);
    assert.ok(["queued", "running"].includes(now.state), `the job ended without streaming: ${JSON.stringify(now)}`);
    assert.ok(waited < 1200, "the job did not stream within 2 minutes");
    port = now.live_port;
    if (!port) await sleep(100);
  }
  const { page, errors } = await demoPage();
  // From the session's job list, as a reviewer finds it.
  await page.getByText("Phantom", { exact: true }).click();
  await page.getByText("phantom-01", { exact: true }).click();
  await page.getByText("demo-seed-1", { exact: true }).click();
  const link = page.locator(`#jobs tr[data-job="${again.id}"] a.rerun-link`);
  await link.waitFor({ timeout: 30000 });
  assert.match(await link.getAttribute("href"), new RegExp(`rerun\\.html\\?job=${again.id}`));
  await page.goto(`${base}/rerun.html?job=${again.id}`);
  const status = page.locator("#rerun-status");
  await page.waitForFunction(() => ["ready", "failed"].includes(document.querySelector("#rerun-status")?.dataset.state ?? ""), null, {
    timeout: 120000,
  });
  assert.equal(await status.getAttribute("data-state"), "ready", await status.textContent());
  const hostname = new URL(base).hostname;
  assert.match(await status.textContent(), new RegExp(`recording ${again.id.slice(0, 8)} from rerun\\+http://${hostname}:${port}/proxy`));
  await sleep(1500);
  await page.screenshot({ path: join(shots, "carina-rerun-live.png"), fullPage: true });
  for (let waited = 0; ; waited += 1) {
    const now = await json(`/jobs/${again.id}`);
    if (now.state === "succeeded") break;
    assert.ok(now.state === "running" && waited < 600, JSON.stringify(now));
    await sleep(1000);
  }
  assert.deepEqual(errors.filter((e) => !e.includes("tel.rerun.io")), []);
});
