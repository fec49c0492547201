// Helpers shared by the dashboard's modules: DOM, the API client, errors, toasts, formatting.

export const $ = (sel, root = document) => root.querySelector(sel);
export const el = (tag, attrs = {}, ...children) => {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children) node.append(c);
  return node;
};

/** What the API client needs from the page (set by app.js). */
export const hooks = { key: () => "", onServer: () => {}, onUnauthorized: () => {} };

export class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : `HTTP ${status}`);
    this.status = status;
    this.detail = detail;
  }
}

export async function api(path, { method = "GET", body, raw = false } = {}) {
  const headers = {};
  const key = hooks.key();
  if (key) headers["X-API-Key"] = key;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let res;
  try {
    res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (err) {
    hooks.onServer(false);
    throw new ApiError(0, "the server is unreachable");
  }
  hooks.onServer(true);
  if (!res.ok) {
    let detail = `HTTP ${res.status}`;
    try {
      const data = await res.json();
      if (data && data.detail !== undefined) detail = data.detail;
    } catch { /* not JSON */ }
    if (res.status === 401) hooks.onUnauthorized();
    throw new ApiError(res.status, detail);
  }
  if (raw) return res;
  if (res.status === 204) return null;
  return res.json();
}

/** The field path of a 422 error, without the leading "body"/"query". */
export function fieldOf(err) {
  const loc = Array.isArray(err.loc) ? err.loc.filter((p, i) => !(i === 0 && (p === "body" || p === "query"))) : [];
  return loc.join(".") || "request";
}

/** An ApiError as a DOM fragment: a list naming the fields for 422, a sentence otherwise. */
export function errorNode(err, prefix = "") {
  const box = document.createDocumentFragment();
  if (err instanceof ApiError && Array.isArray(err.detail)) {
    box.append(el("b", { text: `${prefix}${err.status === 422 ? "Invalid input" : "Refused"} (${err.status})` }));
    const ul = el("ul");
    for (const e of err.detail) ul.append(el("li", {}, el("code", { text: fieldOf(e) }), ` ${e.msg ?? ""}`));
    box.append(ul);
  } else {
    const status = err instanceof ApiError && err.status ? ` (${err.status})` : "";
    box.append(el("b", { text: `${prefix}${err.message || err}${status}` }));
  }
  return box;
}

export function errorText(err) {
  if (err instanceof ApiError && Array.isArray(err.detail)) {
    return err.detail.map((e) => `${fieldOf(e)}: ${e.msg ?? ""}`).join("; ");
  }
  return String(err.message || err);
}

export function toast(title, body = "", kind = "") {
  const t = el("div", { class: `toast ${kind}`, role: kind === "err" ? "alert" : "status" }, el("b", { text: title }));
  if (body) t.append(typeof body === "string" ? document.createTextNode(body) : body);
  $("#toasts").append(t);
  setTimeout(() => t.remove(), kind === "err" ? 9000 : 4500);
}

export const fmt = (x, d = 1) => (x === null || x === undefined || !Number.isFinite(x) ? "—" : x.toFixed(d));
export function fmtDur(s) {
  if (s === null || !Number.isFinite(s)) return "—";
  if (s < 0) s = 0;
  if (s < 60) return `${s.toFixed(0)} s`;
  if (s < 3600) return `${Math.floor(s / 60)}m ${String(Math.floor(s % 60)).padStart(2, "0")}s`;
  return `${Math.floor(s / 3600)}h ${String(Math.floor((s % 3600) / 60)).padStart(2, "0")}m`;
}
export const shortId = (id) => id.slice(0, 8);
export function download(name, text, type = "application/json") {
  const url = URL.createObjectURL(new Blob([text], { type }));
  const a = el("a", { href: url, download: name });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}
