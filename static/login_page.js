// The log-in page: posts the name and password (or a one-time link's ticket), and on success goes back to
// where the person came from.

const form = document.querySelector("#login");
const error = document.querySelector("#login-error");

function goBack() {
  const next = new URLSearchParams(location.search).get("next");
  // Only a path of carina's own: never a page of another site.
  location.assign(next && next.startsWith("/") && !next.startsWith("//") ? next : "/");
}

function showProblem(problem, status) {
  error.textContent = problem.detail || `log-in failed (${status})`;
  error.hidden = false;
}

async function logIn(body) {
  const response = await fetch("/api/v1/login", {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify(body),
  });
  if (response.ok) return true;
  showProblem(await response.json().catch(() => ({})), response.status);
  return false;
}

// A one-time link (`carina demo` prints one) carries its ticket after the #, which browsers never send to a
// server or keep in a referrer; it is taken out of the address before it is used.
const ticket = new URLSearchParams(location.hash.slice(1)).get("ticket");
if (ticket) {
  history.replaceState(null, "", location.pathname + location.search);
  logIn({ ticket }).then((ok) => {
    if (ok) goBack();
    else error.textContent += " — the link works once and for ten minutes; log in with the name and password instead.";
  });
}

form.onsubmit = async (event) => {
  event.preventDefault();
  error.hidden = true;
  if (await logIn({ name: form.name.value, password: form.password.value })) {
    goBack();
    return;
  }
  form.password.value = "";
  form.password.focus();
};
