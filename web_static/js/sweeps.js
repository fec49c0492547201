// Sweeps page: build a sweep on a saved plan (or a preset), watch its progress, read the table and the plots,
// open any row as a run in mission control. Talks to /api/sweeps only; no framework.

const $ = (sel) => document.querySelector(sel);
const state = { key: localStorage.getItem("rsv.apiKey") || "", current: null, timer: null, sort: null, rows: [] };
const METRICS = ["availability", "coverage_fraction", "h_mean_rel", "h_p95_rel", "energy_margin_mv",
  "charge_cycles_per_boat", "time_to_first_coverage_s", "survived", "wall_s"];

class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : JSON.stringify(detail));
    this.status = status;
    this.detail = detail;
  }
}

async function api(path, { method = "GET", body, raw = false } = {}) {
  const headers = {};
  if (state.key) headers["X-API-Key"] = state.key;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  if (!res.ok) {
    let detail = `HTTP ${res.status}`;
    try { const d = await res.json(); if (d && d.detail !== undefined) detail = d.detail; } catch { /* not JSON */ }
    if (res.status === 401) $("#apikey-box").hidden = false;
    throw new ApiError(res.status, detail);
  }
  if (raw) return res;
  return res.status === 204 ? null : res.json();
}

function describe(err) {
  if (Array.isArray(err.detail)) return err.detail.map((e) => `${(e.loc || []).join(".")}: ${e.msg}`).join("\n");
  return err.message;
}

// --- the form ---------------------------------------------------------------------------------------------

async function loadBases() {
  const sel = $("#base");
  sel.innerHTML = "";
  let plans = [];
  try {
    const data = await api("/api/scenarios?limit=200");
    plans = data.items || data || [];
  } catch { /* no saved plans in this service: presets only */ }
  if (plans.length) {
    const g = document.createElement("optgroup");
    g.label = "Saved plans";
    for (const p of plans) g.append(new Option(p.name, `plan:${p.id}`));
    sel.append(g);
  }
  const presets = await api("/api/presets");
  const g = document.createElement("optgroup");
  g.label = "Presets";
  for (const p of presets.items || presets) {
    const name = typeof p === "string" ? p : p.name;
    g.append(new Option(name, `preset:${name}`));
  }
  sel.append(g);
  $("#base-hint").textContent = plans.length ? "" : "No saved plan yet: save one in mission control, or start from a preset.";
}

function addAxis(path = "", values = "") {
  const row = document.createElement("div");
  row.className = "axis-row";
  row.innerHTML = `
    <label class="field"><span>Path</span><input class="ax-path" list="paths" spellcheck="false"></label>
    <label class="field"><span>Values</span><input class="ax-values" spellcheck="false" placeholder="4, 6, 8  or  0.2..1.0:5"></label>
    <button type="button" class="btn btn-small btn-ghost ax-del" aria-label="remove axis">✕</button>`;
  row.querySelector(".ax-path").value = path;
  row.querySelector(".ax-values").value = values;
  row.querySelector(".ax-del").addEventListener("click", () => row.remove());
  $("#axes").append(row);
}

function parseValues(text, mode) {
  const t = text.trim();
  const range = t.match(/^(-?[\d.eE+-]+)\s*\.\.\s*(-?[\d.eE+-]+)(?::(\d+))?$/);
  if (range) {
    const ax = { low: Number(range[1]), high: Number(range[2]) };
    if (range[3]) ax.num = Number(range[3]);
    else if (mode === "grid") ax.num = 5;
    return ax;
  }
  if (t.startsWith("[")) return { values: JSON.parse(t) };
  return { values: t.split(",").map((s) => s.trim()).filter(Boolean).map((s) => (Number.isFinite(Number(s)) ? Number(s) : s)) };
}

function buildSweep() {
  const mode = $("#mode").value;
  const axes = [];
  for (const row of document.querySelectorAll(".axis-row")) {
    const path = row.querySelector(".ax-path").value.trim();
    const values = row.querySelector(".ax-values").value;
    if (!path) continue;
    axes.push({ path, ...parseValues(values, mode) });
  }
  const [kind, ref] = $("#base").value.split(/:(.*)/s);
  const sweep = { name: $("#name").value.trim() || "sweep", base: { [kind]: ref }, axes, mode, seed: Number($("#seed").value) || 0 };
  const duration = Number($("#duration").value);
  if (duration > 0) sweep.set = { duration_s: duration };
  if (mode !== "grid") sweep.samples = Number($("#samples").value) || 1;
  return sweep;
}

async function submit(ev) {
  ev.preventDefault();
  $("#form-errors").textContent = "";
  let sweep;
  try {
    sweep = buildSweep();
  } catch (err) {
    $("#form-errors").textContent = `values: ${err.message}`;
    return;
  }
  $("#start").disabled = true;
  try {
    const rec = await api(`/api/sweeps?logs=${$("#logs").value}`, { method: "POST", body: sweep });
    await refreshList();
    select(rec.id);
  } catch (err) {
    $("#form-errors").textContent = describe(err);
  } finally {
    $("#start").disabled = false;
  }
}

// --- list and detail --------------------------------------------------------------------------------------

const ACTIVE = new Set(["queued", "running"]);

async function refreshList() {
  const data = await api("/api/sweeps?limit=100");
  const ul = $("#sweeps");
  ul.innerHTML = "";
  $("#sweeps-empty").hidden = data.items.length > 0;
  $("#sweeps-count").textContent = data.total ? `${data.total} total` : "";
  for (const s of data.items) {
    const li = document.createElement("li");
    li.dataset.id = s.id;
    li.classList.toggle("active", s.id === state.current);
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = s.name;
    b.addEventListener("click", () => select(s.id));
    const st = document.createElement("span");
    st.className = "muted small mono";
    st.textContent = `${s.done}/${s.total} · ${s.status}`;
    li.append(b, st);
    ul.append(li);
  }
}

function fmt(v) {
  if (v === null || v === undefined) return "–";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toPrecision(4);
  return String(v);
}

function renderTable(sweep, rows) {
  const cols = ["index", "status", ...sweep.columns, "n_vehicles", ...METRICS];
  const thead = $("#d-table thead");
  const tbody = $("#d-table tbody");
  thead.innerHTML = "";
  const tr = document.createElement("tr");
  for (const c of [...cols, ""]) {
    const th = document.createElement("th");
    th.textContent = c;
    th.scope = "col";
    if (c === "status" || sweep.columns.includes(c)) th.className = "txt";
    if (c) th.addEventListener("click", () => { state.sort = state.sort === c ? `-${c}` : c; renderTable(sweep, state.rows); });
    tr.append(th);
  }
  thead.append(tr);
  let sorted = rows;
  if (state.sort) {
    const desc = state.sort.startsWith("-");
    const key = desc ? state.sort.slice(1) : state.sort;
    sorted = [...rows].sort((a, b) => ((a[key] ?? -Infinity) > (b[key] ?? -Infinity) ? 1 : -1) * (desc ? -1 : 1));
  }
  tbody.innerHTML = "";
  for (const r of sorted) {
    const row = document.createElement("tr");
    for (const c of cols) {
      const td = document.createElement("td");
      td.textContent = fmt(r[c]);
      if (c === "status" || sweep.columns.includes(c)) td.className = "txt";
      if (c === "status" && r.error) td.title = r.error;
      row.append(td);
    }
    const td = document.createElement("td");
    if (r.status === "ok" || r.status === "failed") {
      const b = document.createElement("button");
      b.type = "button";
      b.className = "btn btn-small";
      b.textContent = "open run";
      b.addEventListener("click", () => openRun(sweep.id, r.index, b));
      td.append(b);
    }
    row.append(td);
    tbody.append(row);
  }
}

async function renderPlots(sweep) {
  const box = $("#d-plots");
  const names = await api(`/api/sweeps/${sweep.id}/plots`);
  if (box.dataset.for === `${sweep.id}:${names.join(",")}`) return;
  box.dataset.for = `${sweep.id}:${names.join(",")}`;
  box.innerHTML = "";
  for (const name of names) {
    const res = await api(`/api/sweeps/${sweep.id}/plots/${encodeURIComponent(name)}`, { raw: true });
    const fig = document.createElement("figure");
    const img = document.createElement("img");
    img.src = URL.createObjectURL(await res.blob());
    img.alt = name.replace(/\.png$/, "").replaceAll("_", " ");
    const cap = document.createElement("figcaption");
    cap.textContent = img.alt;
    fig.append(img, cap);
    box.append(fig);
  }
}

async function refreshDetail() {
  const id = state.current;
  if (!id) return;
  let sweep;
  try {
    sweep = await api(`/api/sweeps/${id}`);
  } catch (err) {
    if (err.status === 404) { state.current = null; $("#detail").hidden = true; }
    return;
  }
  $("#detail").hidden = false;
  $("#d-name").textContent = sweep.name;
  const st = $("#d-status");
  st.textContent = sweep.status;
  st.className = `pill ${sweep.status === "finished" ? "pill-ok" : sweep.status === "failed" ? "pill-bad" : ACTIVE.has(sweep.status) ? "pill-wait" : "pill-warn"}`;
  $("#d-progress").style.width = `${sweep.total ? (100 * sweep.done) / sweep.total : 0}%`;
  $("#d-counts").textContent = `${sweep.done}/${sweep.total} runs · ${sweep.failed} failed`;
  $("#d-eta").textContent = sweep.eta_s != null && ACTIVE.has(sweep.status) ? `ETA ${Math.round(sweep.eta_s)} s` : "";
  $("#d-error").textContent = sweep.error || "";
  $("#d-cancel").textContent = ACTIVE.has(sweep.status) ? "Cancel" : "Delete";
  $("#d-resume").hidden = !["cancelled", "interrupted"].includes(sweep.status);
  state.rows = await api(`/api/sweeps/${id}/results`);
  renderTable(sweep, state.rows);
  if (!ACTIVE.has(sweep.status)) await renderPlots(sweep);
  clearTimeout(state.timer);
  if (ACTIVE.has(sweep.status)) state.timer = setTimeout(() => { refreshDetail(); refreshList(); }, 1000);
  else refreshList();
}

function select(id) {
  state.current = id;
  state.sort = null;
  $("#d-plots").innerHTML = "";
  $("#d-plots").dataset.for = "";
  history.replaceState(null, "", `#sweep=${id}`);
  for (const li of document.querySelectorAll("#sweeps li")) li.classList.toggle("active", li.dataset.id === id);
  refreshDetail();
}

async function openRun(sweepId, index, button) {
  button.disabled = true;
  try {
    const run = await api(`/api/sweeps/${sweepId}/runs/${index}/open`, { method: "POST" });
    location.href = `index.html#run=${run.id}`;
  } catch (err) {
    button.disabled = false;
    $("#d-error").textContent = describe(err);
  }
}

async function download(fmtName) {
  const res = await api(`/api/sweeps/${state.current}/results?format=${fmtName}`, { raw: true });
  const url = URL.createObjectURL(await res.blob());
  const a = document.createElement("a");
  a.href = url;
  a.download = `sweep-${state.current.slice(0, 8)}.${fmtName}`;
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 5000);
}

async function cancelOrDelete() {
  const id = state.current;
  const sweep = await api(`/api/sweeps/${id}`);
  if (ACTIVE.has(sweep.status)) {
    await api(`/api/sweeps/${id}`, { method: "DELETE" });
  } else if (confirm(`Delete sweep "${sweep.name}" and its results?`)) {
    await api(`/api/sweeps/${id}`, { method: "DELETE" });
    state.current = null;
    $("#detail").hidden = true;
    history.replaceState(null, "", "#");
  }
  await refreshList();
  await refreshDetail();
}

// --- start ------------------------------------------------------------------------------------------------

function init() {
  $("#sweep-form").addEventListener("submit", submit);
  $("#add-axis").addEventListener("click", () => addAxis());
  $("#d-csv").addEventListener("click", () => download("csv"));
  $("#d-parquet").addEventListener("click", () => download("parquet"));
  $("#d-json").addEventListener("click", () => download("json"));
  $("#d-cancel").addEventListener("click", cancelOrDelete);
  $("#d-resume").addEventListener("click", async () => { await api(`/api/sweeps/${state.current}/resume`, { method: "POST" }); refreshDetail(); });
  $("#apikey-save").addEventListener("click", () => {
    state.key = $("#apikey").value.trim();
    localStorage.setItem("rsv.apiKey", state.key);
    $("#apikey-box").hidden = true;
    start();
  });
  addAxis("vehicles.count", "4, 6, 8");
  addAxis("gains.barrier.alpha_per_s", "0.25, 0.5, 1.0");
  start();
}

async function start() {
  try {
    await loadBases();
    await refreshList();
    const m = location.hash.match(/sweep=([0-9a-f]{32})/);
    if (m) select(m[1]);
  } catch (err) {
    $("#form-errors").textContent = describe(err);
  }
}

init();
