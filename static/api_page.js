// The API reference page: the server's OpenAPI document, grouped by tag.
const doc = await fetch("/api/v1/openapi.json").then((r) => r.json());
document.querySelector("#version").textContent = `v${doc.info.version} · OpenAPI ${doc.openapi}`;
document.querySelector("#description").textContent = doc.info.description || "";
const el = (tag, content, cls) => { const e = document.createElement(tag); if (content != null) e.textContent = content; if (cls) e.className = cls; return e; };
const refName = (schema) => schema && schema.$ref ? schema.$ref.split("/").pop() : null;
const describe = (schema) => {
  if (!schema) return "";
  if (schema.$ref) return refName(schema);
  if (schema.type === "array") return `${describe(schema.items)}[]`;
  if (schema.oneOf) return schema.oneOf.map(describe).join(" | ");
  return [].concat(schema.type || "object").join(" | ");
};
const byTag = new Map();
for (const [path, item] of Object.entries(doc.paths)) {
  for (const [method, op] of Object.entries(item)) {
    const tag = (op.tags && op.tags[0]) || "other";
    if (!byTag.has(tag)) byTag.set(tag, []);
    byTag.get(tag).push({ path, method, op });
  }
}
const root = document.querySelector("#operations");
for (const tag of doc.tags || []) {
  root.append(el("h2", tag.name), el("p", tag.description, "muted"));
  for (const { path, method, op } of byTag.get(tag.name) || []) {
    const details = el("details", null, "op");
    const summary = el("summary");
    summary.append(el("span", method, `method ${method}`), el("span", path, "path"), el("span", op.summary || "", "muted"));
    const body = el("div", null, "body");
    if (op.description) body.append(el("p", op.description));
    const params = (op.parameters || []).map((p) => `${p.name} (${p.in}${p.required ? ", required" : ""}): ${describe(p.schema)}${p.description ? " — " + p.description : ""}`);
    if (params.length) { body.append(el("h4", "Parameters")); body.append(el("pre", params.join("\n"))); }
    if (op.requestBody) {
      const types = Object.entries(op.requestBody.content || {}).map(([t, c]) => `${t}: ${describe(c.schema)}`);
      body.append(el("h4", "Request body"), el("pre", types.join("\n")));
    }
    const responses = Object.entries(op.responses || {}).map(([code, r]) => {
      const types = Object.entries(r.content || {}).map(([t, c]) => `${t} ${describe(c.schema)}`).join(", ");
      return `${code}  ${types}${r.description ? "  — " + r.description : ""}`;
    });
    body.append(el("h4", "Responses"), el("pre", responses.join("\n")));
    details.append(summary, body);
    root.append(details);
  }
}
const schemas = document.querySelector("#schemas");
for (const [name, schema] of Object.entries((doc.components && doc.components.schemas) || {})) {
  const details = el("details", null, "op");
  const summary = el("summary");
  summary.append(el("span", name, "path"));
  details.append(summary, el("pre", JSON.stringify(schema, null, 2)));
  schemas.append(details);
}
