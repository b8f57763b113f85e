// The log-in page: posts the name and password, and on success goes back to where the person came from.

const form = document.querySelector("#login");
const error = document.querySelector("#login-error");

form.onsubmit = async (event) => {
  event.preventDefault();
  error.hidden = true;
  const body = { name: form.name.value, password: form.password.value };
  const response = await fetch("/api/v1/login", {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify(body),
  });
  if (response.ok) {
    const next = new URLSearchParams(location.search).get("next");
    // Only a path of carina's own: never a page of another site.
    location.assign(next && next.startsWith("/") && !next.startsWith("//") ? next : "/");
    return;
  }
  const problem = await response.json().catch(() => ({}));
  error.textContent = problem.detail || `log-in failed (${response.status})`;
  error.hidden = false;
  form.password.value = "";
  form.password.focus();
};
