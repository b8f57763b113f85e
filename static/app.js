// The first page: browse projects → subjects → sessions, upload assets, run and follow jobs.
// Plain ES modules (the resumable uploader is the one built one, from web/src/upload/); everything goes through
// the public REST API.

import { showMembers } from "./members_panel.js";
import { resumableUpload } from "./build/upload.js";

const api = "/api/v1";
const $ = (selector) => document.querySelector(selector);

const state = { project: null, subject: null, session: null, events: null, jobs: new Map(), logJob: null, notesTag: null, csrf: null, me: null };

// A change made under a log-in carries the session's CSRF token: the cookie alone does not make a request the
// page's own.
function withCsrf(options) {
  const method = (options.method || "GET").toUpperCase();
  if (!state.csrf || method === "GET" || method === "HEAD") return options;
  return { ...options, headers: { ...(options.headers || {}), "x-csrf-token": state.csrf } };
}

async function call(path, options = {}) {
  const response = await fetch(api + path, withCsrf(options));
  if (response.status === 204) return null;
  const type = response.headers.get("content-type") || "";
  const body = type.includes("json") ? await response.json() : await response.text();
  if (!response.ok) {
    const message = body && body.detail ? `${body.detail} (${body.code})` : `${response.status}`;
    throw new Error(message);
  }
  return body;
}

const postJson = (path, value) =>
  call(path, { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(value) });

async function listAll(path) {
  const items = [];
  let cursor = null;
  do {
    const sep = path.includes("?") ? "&" : "?";
    const page = await call(`${path}${sep}limit=500${cursor ? `&cursor=${cursor}` : ""}`);
    items.push(...page.items);
    cursor = page.next_cursor;
  } while (cursor);
  return items;
}

function showError(error) {
  const box = $("#error");
  box.textContent = error.message || String(error);
  box.hidden = false;
  setTimeout(() => (box.hidden = true), 8000);
}

const text = (tag, content, className) => {
  const el = document.createElement(tag);
  el.textContent = content;
  if (className) el.className = className;
  return el;
};

function bytes(n) {
  const units = ["B", "KiB", "MiB", "GiB", "TiB"];
  let i = 0;
  while (n >= 1024 && i < units.length - 1) { n /= 1024; i++; }
  return `${n.toFixed(i ? 1 : 0)} ${units[i]}`;
}

const when = (iso) => (iso ? new Date(iso).toLocaleString() : "");

function select(kind, record) {
  document.querySelectorAll("ul.tree span.selected").forEach((el) => el.classList.remove("selected"));
  const el = document.querySelector(`[data-id="${record.id}"]`);
  if (el) el.classList.add("selected");
  for (const view of ["welcome", "project-view", "subject-view", "session-view"]) $(`#${view}`).hidden = true;
  if (state.events) { state.events.close(); state.events = null; }
  if (kind === "project") { state.project = record; showProject(record); }
  if (kind === "subject") { state.subject = record; showSubject(record); }
  if (kind === "session") { state.session = record; showSession(record).catch(showError); }
}

async function loadTree() {
  const list = $("#projects");
  list.replaceChildren();
  for (const project of await listAll("/projects")) {
    const li = document.createElement("li");
    const label = text("span", project.name, "kind-project");
    label.dataset.id = project.id;
    const children = document.createElement("ul");
    label.onclick = async () => {
      select("project", project);
      children.replaceChildren();
      for (const subject of await listAll(`/projects/${project.id}/subjects`)) {
        const sli = document.createElement("li");
        const slabel = text("span", subject.label, "kind-subject");
        slabel.dataset.id = subject.id;
        const sessions = document.createElement("ul");
        slabel.onclick = async (event) => {
          event.stopPropagation();
          select("subject", subject);
          sessions.replaceChildren();
          for (const session of await listAll(`/subjects/${subject.id}/sessions`)) {
            const eli = document.createElement("li");
            const elabel = text("span", session.label, "kind-session");
            elabel.dataset.id = session.id;
            elabel.onclick = (e) => { e.stopPropagation(); select("session", session); };
            eli.append(elabel);
            sessions.append(eli);
          }
        };
        sli.append(slabel, sessions);
        children.append(sli);
      }
    };
    li.append(label, children);
    list.append(li);
  }
}

function showProject(project) {
  $("#project-view").hidden = false;
  $("#project-title").textContent = project.name;
  $("#project-description").textContent = project.description || "";
  showMembers(project, state.me, call, showError).catch(showError);
}

function showSubject(subject) {
  $("#subject-view").hidden = false;
  $("#subject-title").textContent = `Subject ${subject.label}`;
}

async function showSession(session) {
  $("#session-view").hidden = false;
  $("#session-title").textContent = `Session ${session.label}`;
  $("#session-meta").textContent = session.acquired_on ? `acquired on ${session.acquired_on}` : "";
  await loadNotes(session.id);
  $("#job-log").hidden = true;
  showOnly(null);
  await Promise.all([loadAssets(session), loadJobs(session)]);
  state.events = new EventSource(`${api}/events/jobs?session_id=${session.id}`);
  state.events.addEventListener("job", (event) => {
    const job = JSON.parse(event.data);
    state.jobs.set(job.id, job);
    renderJobs();
    if (job.state === "succeeded" && job.result_asset_ids.length) loadAssets(session);
    if (state.logJob === job.id) showLog(job.id);
  });
}

// The session's notes are edited against the version they were read at (If-Match), so that of two people
// editing them at once the second is told of the first's edit instead of overwriting it.
async function loadNotes(sessionId) {
  const response = await fetch(`${api}/sessions/${sessionId}`);
  if (!response.ok) throw new Error(`session: ${response.status}`);
  const session = await response.json();
  state.notesTag = response.headers.get("etag");
  $("#session-notes [name=description]").value = session.description;
  $("#notes-status").textContent = "";
  return session;
}

async function saveNotes(event) {
  event.preventDefault();
  const description = $("#session-notes [name=description]").value;
  const response = await fetch(`${api}/sessions/${state.session.id}`, withCsrf({
    method: "PATCH",
    headers: { "content-type": "application/json", "if-match": state.notesTag },
    body: JSON.stringify({ description }),
  }));
  const body = await response.json();
  if (response.status === 412) {
    // Keep what this person typed; show what the other wrote, and let a second save replace it knowingly.
    const current = await fetch(`${api}/sessions/${state.session.id}`);
    const theirs = await current.json();
    state.notesTag = current.headers.get("etag");
    $("#notes-status").textContent =
      `Someone changed these notes meanwhile, to “${theirs.description}”. Save again to replace them with yours.`;
    return;
  }
  if (!response.ok) throw new Error(`${body.detail} (${body.code})`);
  state.notesTag = response.headers.get("etag");
  $("#notes-status").textContent = "saved";
}

async function loadAssets(session) {
  const body = $("#assets tbody");
  const assets = await listAll(`/sessions/${session.id}/assets`);
  body.replaceChildren();
  for (const asset of assets) {
    const row = document.createElement("tr");
    const check = document.createElement("input");
    check.type = "checkbox";
    check.value = asset.id;
    const pick = document.createElement("td");
    pick.append(check);
    const link = document.createElement("a");
    link.href = `${api}/assets/${asset.id}/content`;
    link.textContent = "download";
    const dl = document.createElement("td");
    dl.append(link);
    const viewers = { ct_volume: showVolume, tracking_log: showTrack, video: showVideo };
    if (asset.kind === "shape_model" && asset.file_name.endsWith(".json")) {
      viewers.shape_model = (a) => showModel(a, assets);
    }
    if (viewers[asset.kind]) {
      const view = text("button", "view", "secondary");
      view.onclick = () => viewers[asset.kind](asset).catch(showError);
      dl.append(" ", view);
    }
    row.append(
      pick,
      text("td", asset.file_name),
      text("td", asset.kind),
      text("td", bytes(asset.size_bytes)),
      text("td", asset.sha256.slice(0, 12) + "…", "hash"),
      text("td", `${when(asset.created_at)} · ${asset.created_by}`),
      dl,
    );
    row.title = asset.sha256;
    body.append(row);
  }
  // A session with an airway model opens on it: the breathing airway is what a reviewer looks at first.
  const model = assets.find((a) => a.kind === "shape_model" && a.file_name === "shape_model.json");
  if (model && state.shownModel !== model.id) {
    state.shownModel = model.id;
    showModel(model, assets).catch(showError);
  }
  if (!assets.length) {
    const row = document.createElement("tr");
    const cell = text("td", "No assets yet.", "muted");
    cell.colSpan = 7;
    row.append(cell);
    body.append(row);
  }
}

const viewer = { asset: null, url: null };

async function showVolume(asset) {
  showOnly("ct-viewer");
  viewer.asset = asset;
  const f = asset.metadata.format || {};
  $("#ct-title").textContent = `${asset.file_name} · ${f.format || ""} ${f.dims ? f.dims.join("×") : ""}`;
  const form = $("#ct-controls");
  form.index.value = -1;
  await drawSlice(true);
}

async function drawSlice(middle) {
  const form = $("#ct-controls");
  const query = new URLSearchParams({ plane: form.plane.value, window: form.window.value });
  if (!middle) query.set("index", form.index.value);
  const response = await fetch(`${api}/assets/${viewer.asset.id}/slice.png?${query}`);
  if (!response.ok) {
    const problem = await response.json();
    throw new Error(`${problem.detail} (${problem.code})`);
  }
  const count = Number(response.headers.get("x-slice-count"));
  const index = Number(response.headers.get("x-slice-index"));
  form.index.max = count - 1;
  form.index.value = index;
  $("#ct-index").textContent = `slice ${index + 1} of ${count} · ${response.headers.get("x-pixel-mm")} mm pixels`;
  if (viewer.url) URL.revokeObjectURL(viewer.url);
  viewer.url = URL.createObjectURL(await response.blob());
  const img = $("#ct-image");
  img.src = viewer.url;
  img.onload = () => { img.style.width = `${Math.max(384, img.naturalWidth)}px`; };
}

async function showModel(asset, assets) {
  showOnly("airway-viewer");
  const { showAirwayModelOf } = await import("./airway_view.js");
  await showAirwayModelOf($("#airway-viewer"), asset, assets);
}

function showOnly(id) {
  for (const v of ["ct-viewer", "track-viewer", "video-viewer", "airway-viewer"]) $(`#${v}`).hidden = v !== id;
}

const video = { asset: null, url: null };

async function showVideo(asset) {
  showOnly("video-viewer");
  video.asset = asset;
  const f = asset.metadata.format || {};
  $("#video-title").textContent =
    `${asset.file_name} · ${f.codec || ""} ${f.width}×${f.height} · ${f.fps} fps · ${f.frames} frames${f.interlaced ? " · interlaced" : ""}`;
  const form = $("#video-controls");
  form.frame.max = Math.max(0, (f.frames || 1) - 1);
  form.frame.value = 0;
  const calibrations = await listAll(`/sessions/${asset.session_id}/assets?kind=camera_calibration`);
  form.calibration.replaceChildren(...calibrations.map((c) => new Option(c.file_name, c.id)));
  form.calibration.hidden = !calibrations.length;
  await drawFrame();
}

async function drawFrame() {
  const form = $("#video-controls");
  const query = new URLSearchParams({ mode: form.mode.value, format: "jpeg" });
  if (form.mode.value === "undistorted") query.set("calibration", form.calibration.value);
  const response = await fetch(`${api}/assets/${video.asset.id}/frames/${form.frame.value}?${query}`);
  if (!response.ok) {
    const problem = await response.json();
    throw new Error(`${problem.detail} (${problem.code})`);
  }
  const index = Number(response.headers.get("x-frame-index"));
  $("#video-index").textContent =
    `frame ${index + 1} of ${response.headers.get("x-frame-count")} · t = ${Number(response.headers.get("x-frame-time")).toFixed(3)} s`;
  if (video.url) URL.revokeObjectURL(video.url);
  video.url = URL.createObjectURL(await response.blob());
  $("#video-image").src = video.url;
}

async function showTrack(asset) {
  showOnly("track-viewer");
  $("#track-viewer").hidden = false;
  $("#track-title").textContent = `${asset.file_name} · EM track`;
  const data = await call(`/assets/${asset.id}/samples`);
  const canvas = $("#track-canvas");
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const colours = ["#f4a259", "#5bc0eb", "#9bc53d", "#e55934", "#c879ff", "#fde74c"];
  const points = data.tools.flatMap((t) => t.samples.filter((s) => s.position).map((s) => s.position));
  if (!points.length) { $("#track-legend").textContent = "no valid samples"; return; }
  const lo = [0, 1, 2].map((a) => Math.min(...points.map((p) => p[a])));
  const hi = [0, 1, 2].map((a) => Math.max(...points.map((p) => p[a])));
  // Two views side by side: from above (x right, y down) and from the side (y right, z up).
  const views = [{ a: 0, b: 1, flip: false, x0: 10, label: "x–y" }, { a: 1, b: 2, flip: true, x0: canvas.width / 2 + 10, label: "y–z" }];
  const w = canvas.width / 2 - 20, h = canvas.height - 40;
  for (const view of views) {
    const span = Math.max(hi[view.a] - lo[view.a], hi[view.b] - lo[view.b], 1e-6);
    const px = (p) => view.x0 + ((p[view.a] - lo[view.a]) / span) * w;
    const py = (p) => 20 + (view.flip ? 1 - (p[view.b] - lo[view.b]) / span : (p[view.b] - lo[view.b]) / span) * h;
    ctx.fillStyle = "#8b93a7";
    ctx.fillText(`${view.label} (${span.toFixed(1)} mm across)`, view.x0, 12);
    data.tools.forEach((tool, n) => {
      ctx.strokeStyle = colours[n % colours.length];
      ctx.beginPath();
      let drawing = false;
      for (const s of tool.samples) {
        if (!s.position) { drawing = false; continue; }
        if (drawing) ctx.lineTo(px(s.position), py(s.position)); else ctx.moveTo(px(s.position), py(s.position));
        drawing = true;
      }
      ctx.stroke();
    });
  }
  $("#track-legend").replaceChildren(...data.tools.map((t, n) => {
    const valid = t.samples.filter((s) => s.position).length;
    const span = text("span", `■ ${t.name} (${t.dof}-DoF, ${valid}/${t.samples.length} valid)  `);
    span.style.color = colours[n % colours.length];
    return span;
  }));
}

async function loadJobs(session) {
  state.jobs.clear();
  for (const job of await listAll(`/jobs?session_id=${session.id}`)) state.jobs.set(job.id, job);
  renderJobs();
}

function renderJobs() {
  const body = $("#jobs tbody");
  body.replaceChildren();
  const jobs = [...state.jobs.values()].filter((j) => state.session && j.session_id === state.session.id);
  jobs.sort((a, b) => (a.id < b.id ? 1 : -1));
  for (const job of jobs) {
    const row = document.createElement("tr");
    row.dataset.job = job.id;
    const bar = document.createElement("progress");
    bar.max = 1;
    bar.value = job.progress;
    const progress = document.createElement("td");
    progress.append(bar, text("span", ` ${Math.round(job.progress * 100)}%`));
    const actions = document.createElement("td");
    const log = text("button", "log", "secondary");
    log.onclick = () => showLog(job.id).catch(showError);
    actions.append(log);
    if (job.state === "succeeded" && ["track-video", "re-track", "register-video"].includes(job.kind)) {
      const review = text("a", "review", "review-link");
      review.href = `review.html?job=${job.id}`;
      actions.append(" ", review);
    }
    // A tracking job's recording in the Rerun viewer: live while it runs, stored once it has succeeded.
    const live = job.state === "running" && job.live_port;
    if (["track-video", "re-track"].includes(job.kind) && (live || job.state === "succeeded")) {
      const rerun = text("a", live ? "watch live in Rerun" : "Rerun", "rerun-link");
      rerun.href = `rerun.html?job=${job.id}`;
      actions.append(" ", rerun);
    }
    if (job.state === "queued" || job.state === "running") {
      const cancel = text("button", job.cancel_requested ? "cancelling…" : "cancel", "secondary");
      cancel.disabled = job.cancel_requested;
      cancel.onclick = () => call(`/jobs/${job.id}/cancel`, { method: "POST" }).catch(showError);
      actions.append(" ", cancel);
    }
    row.append(
      text("td", job.kind),
      text("td", job.state, `state-${job.state}`),
      progress,
      text("td", job.error || job.stage),
      text("td", `${job.attempt}/${job.max_attempts}`),
      text("td", when(job.created_at)),
      actions,
    );
    body.append(row);
  }
}

async function showLog(jobId) {
  state.logJob = jobId;
  const lines = await call(`/jobs/${jobId}/log`);
  const pre = $("#job-log");
  pre.textContent = lines.map((l) => `${l.at}  #${l.attempt}  ${l.level.padEnd(5)}  ${l.message}`).join("\n") || "(empty)";
  pre.hidden = false;
}

// Uploads go by tus (static/build/upload.js): in chunks each kept once it is on the server's disk, so a dropped
// connection, or the same file chosen again after a reload, goes on from where the server stands.
function upload(form) {
  const file = form.file.files[0];
  if (!file || !state.session) return;
  const bar = $("#upload-progress");
  const status = $("#upload-status");
  bar.value = 0;
  bar.hidden = false;
  status.textContent = `uploading ${file.name}…`;
  resumableUpload({
    sessionId: state.session.id,
    kind: form.kind.value,
    file,
    csrf: state.csrf,
    onProgress: (fraction) => { bar.value = fraction; },
  }).then(() => {
    bar.hidden = true;
    status.textContent = `stored ${file.name}`;
    form.reset();
    loadAssets(state.session);
  }, (error) => {
    bar.hidden = true;
    showError(error);
    status.textContent = "";
  });
}

// Who is logged in, with a way out; or a way in.
async function showWho() {
  const who = $("#who");
  who.replaceChildren();
  const response = await fetch(`${api}/me`);
  if (!response.ok) {
    // Everything here needs a log-in: go and get one, and come back to this page.
    location.assign(`/login.html?next=${encodeURIComponent(location.pathname + location.search)}`);
    return false;
  }
  const me = await response.json();
  state.me = me;
  state.csrf = me.csrf_token;
  const logout = text("button", "log out", "link");
  logout.onclick = async () => {
    await fetch(`${api}/logout`, withCsrf({ method: "POST" }));
    location.assign("/login.html");
  };
  who.append(text("span", me.name, "muted"), logout);
  return true;
}

async function init() {
  const kinds = ["ct_volume", "video", "tracking_log", "camera_calibration", "mesh", "shape_model", "report", "annotation", "other"];
  const kindSelect = $("#upload select[name=kind]");
  for (const kind of kinds) kindSelect.append(new Option(kind, kind));

  $("#new-project").onsubmit = async (e) => {
    e.preventDefault();
    try { await postJson("/projects", { name: e.target.name.value }); e.target.reset(); await loadTree(); }
    catch (error) { showError(error); }
  };
  $("#new-subject").onsubmit = async (e) => {
    e.preventDefault();
    try {
      await postJson(`/projects/${state.project.id}/subjects`, { label: e.target.label.value });
      e.target.reset();
      document.querySelector(`[data-id="${state.project.id}"]`).click();
    } catch (error) { showError(error); }
  };
  $("#new-session").onsubmit = async (e) => {
    e.preventDefault();
    try {
      const body = { label: e.target.label.value };
      if (e.target.acquired_on.value) body.acquired_on = e.target.acquired_on.value;
      await postJson(`/subjects/${state.subject.id}/sessions`, body);
      e.target.reset();
      document.querySelector(`[data-id="${state.subject.id}"]`).click();
    } catch (error) { showError(error); }
  };
  $("#upload").onsubmit = (e) => { e.preventDefault(); upload(e.target); };
  $("#session-notes").onsubmit = (e) => saveNotes(e).catch(showError);
  $("#ct-controls").oninput = (e) => drawSlice(e.target.name !== "index").catch(showError);
  $("#video-controls").oninput = () => drawFrame().catch(showError);
  $("#select-all").onchange = (e) => {
    document.querySelectorAll("#assets tbody input[type=checkbox]").forEach((c) => (c.checked = e.target.checked));
  };
  $("#verify").onclick = async () => {
    const inputs = [...document.querySelectorAll("#assets tbody input:checked")].map((c) => c.value);
    if (!inputs.length) return showError(new Error("select the assets to verify"));
    try {
      const job = await postJson("/jobs", { session_id: state.session.id, kind: "verify-assets", inputs });
      state.jobs.set(job.id, job);
      renderJobs();
    } catch (error) { showError(error); }
  };

  try {
    const ready = await fetch("/readyz").then((r) => r.json());
    $("#health").textContent = ready.status;
  } catch (_) { $("#health").textContent = "unreachable"; }
  if (await showWho()) await loadTree();
}

init().catch(showError);
