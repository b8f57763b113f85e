// A project's members on its page: everyone in the project sees who else is and in which role; its owners
// (and administrators) give roles, change them and take them away. The server decides; the page only leaves
// out the controls that would be refused.

const ROLES = ["viewer", "reviewer", "curator", "owner"];

const el = (tag, content, className) => {
  const node = document.createElement(tag);
  if (content !== undefined) node.textContent = content;
  if (className) node.className = className;
  return node;
};

// `call(path, options)` is the page's API call (with its CSRF token); `me` is GET /me's answer.
export async function showMembers(project, me, call, onError) {
  const table = document.querySelector("#members tbody");
  const form = document.querySelector("#add-member");
  table.replaceChildren();
  const members = await call(`/projects/${project.id}/members`);
  const mine = members.find((m) => m.user === me.name);
  const manages = me.is_admin || (mine && mine.role === "owner");
  document.querySelector("#my-role").textContent = me.is_admin
    ? "You are an administrator: you may do everything here."
    : mine ? `Your role here: ${mine.role}.` : "";
  const setRole = (userId, role) =>
    call(`/projects/${project.id}/members/${userId}`, {
      method: "PUT",
      headers: { "content-type": "application/json" },
      body: JSON.stringify({ role }),
    });
  const reload = () => showMembers(project, me, call, onError).catch(onError);
  for (const member of members) {
    const row = document.createElement("tr");
    row.dataset.user = member.user;
    const roleCell = el("td");
    if (manages) {
      const choice = document.createElement("select");
      choice.name = "role";
      for (const role of ROLES) choice.append(new Option(role, role, false, role === member.role));
      choice.onchange = () => setRole(member.user_id, choice.value).then(reload, (e) => { onError(e); reload(); });
      roleCell.append(choice);
    } else {
      roleCell.textContent = member.role;
    }
    const actions = el("td");
    if (manages) {
      const remove = el("button", "remove", "link");
      remove.onclick = () =>
        call(`/projects/${project.id}/members/${member.user_id}`, { method: "DELETE" }).then(reload, onError);
      actions.append(remove);
    }
    row.append(el("td", member.user), roleCell,
      el("td", `${new Date(member.granted_at).toLocaleDateString()} by ${member.granted_by}`, "muted"), actions);
    table.append(row);
  }
  if (!members.length) {
    const row = document.createElement("tr");
    const none = el("td", "No one has a role in this project yet: administrators reach it all the same.", "muted");
    none.colSpan = 4;
    row.append(none);
    table.append(row);
  }
  form.hidden = !manages;
  if (!manages) return;
  const people = await call("/users");
  const who = form.querySelector("select[name=user]");
  who.replaceChildren();
  for (const person of people.filter((p) => !members.some((m) => m.user_id === p.id))) {
    who.append(new Option(person.name, person.id));
  }
  form.querySelector("button").disabled = who.options.length === 0;
  form.onsubmit = (event) => {
    event.preventDefault();
    setRole(who.value, form.querySelector("select[name=role]").value).then(reload, onError);
  };
}
