// What the browser tests share: the binary and Chromium they use, a carina started on a free port, and
// Chromium launched headless.

import assert from "node:assert/strict";
import { execFileSync, spawn } from "node:child_process";
import { rmSync } from "node:fs";
import { createInterface } from "node:readline";
import { chromium } from "playwright-core";

export const carinaBin = process.env.CARINA_BIN || new URL("../../target/debug/carina", import.meta.url).pathname;
export const chromiumPath = process.env.CHROMIUM || "/usr/bin/chromium";

/// `carina <command>` on the data folder `dataDir`, on a free port; resolves to the process and its base URL
/// once it says where it listens.
export async function startCarina(command, dataDir, extraEnv = {}) {
  const server = spawn(carinaBin, [command], {
    env: {
      ...process.env, CARINA_BIN: undefined, CARINA_DATA_DIR: dataDir, CARINA_BIND: "127.0.0.1:0",
      CARINA_LOG_FILTER: "warn", CARINA_HEARTBEAT_SECONDS: "0.2", ...extraEnv,
    },
    stdio: ["ignore", "pipe", "inherit"],
  });
  const lines = createInterface({ input: server.stdout });
  const base = await new Promise((resolve, reject) => {
    server.once("exit", (code) => reject(new Error(`carina ${command} exited with ${code}`)));
    lines.once("line", (line) => resolve(line.replace("carina listening on ", "").replace(/\/$/, "")));
  });
  return { server, base };
}

export function launchChromium() {
  return chromium.launch({
    executablePath: chromiumPath,
    args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
      "--disable-component-update", "--disable-sync"],
  });
}

/// Closes the browser, kills the server and removes its data, whichever of them there are.
export async function tearDown({ browser, server, dataDir }) {
  if (browser) await browser.close();
  if (server) server.kill("SIGKILL");
  if (dataDir) rmSync(dataDir, { recursive: true, force: true });
}

/// `carina` on the data folder `dataDir`, as the tests' command line runs it: `(args, stdin) => stdout`.
export function carinaCli(dataDir) {
  return (args, input) =>
    execFileSync(carinaBin, args, {
      input,
      env: { ...process.env, CARINA_BIN: undefined, CARINA_DATA_DIR: dataDir, CARINA_LOG_FILTER: "warn" },
    }).toString();
}

/// The API as a script sees it, with an API token: `api(path, options)` and `post(path, body)` (which expects
/// success and answers the JSON).
export function apiWithToken(base, token) {
  const api = (path, options = {}) =>
    fetch(`${base}/api/v1${path}`, { ...options, headers: { ...(options.headers || {}), authorization: `Bearer ${token}` } });
  const post = async (path, body) => {
    const response = await api(path, { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(body) });
    assert.ok(response.ok, `${path}: ${response.status}`);
    return response.json();
  };
  return { api, post };
}
