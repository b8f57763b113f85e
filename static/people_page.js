// People and tokens: everyone manages their own API tokens; administrators add people, make them
// administrators or not, and set new passwords.

const api = "/api/v1";
const $ = (selector) => document.querySelector(selector);
let csrf = null;

async function call(path, options = {}) {
  const method = (options.method || "GET").toUpperCase();
  const headers = { ...(options.headers || {}) };
  if (csrf && method !== "GET") headers["x-csrf-token"] = csrf;
  const response = await fetch(api + path, { ...options, headers });
  if (response.status === 204) return null;
  const body = await response.json().catch(() => ({}));
  if (!response.ok) throw new Error(body.detail ? `${body.detail} (${body.code})` : `${response.status}`);
  return body;
}

const sendJson = (path, method, value) =>
  call(path, { method, headers: { "content-type": "application/json" }, body: JSON.stringify(value) });

function showError(error) {
  const box = $("#error");
  box.textContent = error.message || String(error);
  box.hidden = false;
  setTimeout(() => (box.hidden = true), 8000);
}

const cell = (content, className) => {
  const td = document.createElement("td");
  td.textContent = content;
  if (className) td.className = className;
  return td;
};
const day = (iso) => (iso ? new Date(iso).toLocaleDateString() : "");

async function loadTokens() {
  const body = $("#tokens tbody");
  body.replaceChildren();
  const now = Date.now();
  for (const token of await call("/me/tokens")) {
    const row = document.createElement("tr");
    row.dataset.name = token.name;
    const gone = token.revoked_at ? `revoked ${day(token.revoked_at)}` : new Date(token.expires_at) < now ? "expired" : day(token.expires_at);
    const actions = document.createElement("td");
    if (!token.revoked_at) {
      const revoke = document.createElement("button");
      revoke.className = "link";
      revoke.textContent = "revoke";
      revoke.onclick = () => call(`/me/tokens/${token.id}`, { method: "DELETE" }).then(loadTokens, showError);
      actions.append(revoke);
    }
    row.append(cell(token.name), cell(token.can_write ? "read and write" : "read only"),
      cell(token.projects ? `${token.projects.length} project(s)` : "all of yours", "muted"),
      cell(day(token.created_at), "muted"), cell(gone, token.revoked_at ? "muted" : ""), actions);
    body.append(row);
  }
}

async function loadPeople(me) {
  const body = $("#people tbody");
  body.replaceChildren();
  for (const person of await call("/users")) {
    const row = document.createElement("tr");
    row.dataset.name = person.name;
    const admin = document.createElement("input");
    admin.type = "checkbox";
    admin.checked = person.is_admin;
    admin.title = "administrator";
    // Nobody takes away their own keys by a slip of the mouse.
    admin.disabled = person.name === me.name;
    admin.onchange = () =>
      sendJson(`/users/${person.id}`, "PATCH", { is_admin: admin.checked }).then(() => loadPeople(me), showError);
    const adminCell = document.createElement("td");
    adminCell.append(admin);
    const reset = document.createElement("form");
    reset.className = "inline";
    const password = document.createElement("input");
    password.type = "password";
    password.name = "password";
    password.placeholder = "12 characters or more";
    password.autocomplete = "new-password";
    password.minLength = 12;
    password.required = true;
    const set = document.createElement("button");
    set.className = "secondary";
    set.textContent = "set";
    reset.append(password, set);
    reset.onsubmit = (event) => {
      event.preventDefault();
      sendJson(`/users/${person.id}`, "PATCH", { password: password.value })
        .then(() => { password.value = ""; password.placeholder = "set; their sessions ended"; }, showError);
    };
    const resetCell = document.createElement("td");
    resetCell.append(reset);
    row.append(cell(person.name), adminCell, cell(`${day(person.created_at)} by ${person.created_by}`, "muted"), resetCell);
    body.append(row);
  }
}

async function init() {
  const response = await fetch(`${api}/me`);
  if (!response.ok) {
    location.assign(`/login.html?next=${encodeURIComponent(location.pathname)}`);
    return;
  }
  const me = await response.json();
  csrf = me.csrf_token;
  $("#who").textContent = me.is_admin ? `${me.name} (administrator)` : me.name;
  $("#new-token").onsubmit = async (event) => {
    event.preventDefault();
    const form = event.target;
    try {
      const issued = await sendJson("/me/tokens", "POST", {
        name: form.name.value, can_write: form.can_write.checked, days: Number(form.days.value),
      });
      $("#issued-secret").textContent = issued.secret;
      $("#issued").hidden = false;
      form.reset();
      await loadTokens();
    } catch (error) { showError(error); }
  };
  await loadTokens();
  if (!me.is_admin) return;
  $("#people-section").hidden = false;
  $("#new-person").onsubmit = async (event) => {
    event.preventDefault();
    const form = event.target;
    try {
      await sendJson("/users", "POST", { name: form.name.value, password: form.password.value, is_admin: form.is_admin.checked });
      form.reset();
      await loadPeople(me);
    } catch (error) { showError(error); }
  };
  await loadPeople(me);
}

init().catch(showError);
