// RSV Coverage dashboard: runs, live fleet cards and charts from the WebSocket stream, edits via PATCH.
// Plain ES module, no build step; charts by uPlot (vendored, MIT).

const $ = (sel) => document.querySelector(sel);
const el = (tag, attrs = {}, ...children) => {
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

// --- constants (keep in step with server/viewer.py) ------------------------------------------------
const PALETTE = [
  [255, 112, 67], [41, 182, 246], [255, 213, 79], [171, 71, 188], [102, 187, 106], [236, 64, 122],
  [38, 198, 218], [255, 167, 38], [126, 87, 194], [212, 225, 87], [239, 83, 80], [77, 208, 225],
];
const H_EN_AMBER_MV = 60;
const H_EN_RED_MV = 10;
const MODE_LABEL = { COVER: "covering", RETURN: "returning", CHARGE: "charging", LEAVE: "leaving" };
const ACTIVE = new Set(["queued", "running", "paused"]);
const DEFAULT_DISCHARGE_MV_PER_S = 0.2; // BatterySpec defaults, used until the scenario is known
const DEFAULT_RETURN_SPEED_M_PER_S = 0.5;
const MAX_POINTS = 4000; // chart samples kept per run (older ones are thinned)
const RUNS_POLL_MS = 2000;
const HEALTH_POLL_MS = 3000;
// `?viewer=off` leaves the 3D view out (software-rendered WebGL is costly on small machines).
const VIEWER_OFF = new URLSearchParams(location.search).get("viewer") === "off";

export function vehicleColor(i) {
  if (i < PALETTE.length) return `rgb(${PALETTE[i].join(",")})`;
  return `hsl(${(i * 137.508) % 360}, 65%, 60%)`;
}

// --- state ------------------------------------------------------------------------------------------
const state = {
  config: null,
  key: localStorage.getItem("rsv.apiKey") || "",
  presets: [],
  presetScenario: new Map(), // name -> Scenario JSON
  runScenario: new Map(), // run id -> Scenario JSON (from presets or PATCH answers)
  runs: [],
  selected: null,
  source: "preset",
  ws: null,
  wsRetryMs: 1000,
  wsTimer: null,
  wsEnded: false,
  serverUp: null,
  frames: 0,
  last: null, // latest frame
  hist: null, // chart history for the selected run
  plots: { battery: null, cost: null },
  events: new Map(),
  renderPending: false,
  lastCardRender: 0,
  nVehicles: -1,
};

// --- API --------------------------------------------------------------------------------------------
class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : `HTTP ${status}`);
    this.status = status;
    this.detail = detail;
  }
}

async function api(path, { method = "GET", body, raw = false } = {}) {
  const headers = {};
  if (state.key) headers["X-API-Key"] = state.key;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let res;
  try {
    res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (err) {
    markServer(false);
    throw new ApiError(0, "the server is unreachable");
  }
  markServer(true);
  if (!res.ok) {
    let detail = `HTTP ${res.status}`;
    try {
      const data = await res.json();
      if (data && data.detail !== undefined) detail = data.detail;
    } catch { /* not JSON */ }
    if (res.status === 401) needKey(true);
    throw new ApiError(res.status, detail);
  }
  if (raw) return res;
  if (res.status === 204) return null;
  return res.json();
}

/** The field path of a 422 error, without the leading "body". */
function fieldOf(err) {
  const loc = Array.isArray(err.loc) ? err.loc.filter((p, i) => !(i === 0 && (p === "body" || p === "query"))) : [];
  return loc.join(".") || "request";
}

/** An ApiError as a DOM fragment: a list naming the fields for 422, a sentence otherwise. */
function errorNode(err, prefix = "") {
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

function errorText(err) {
  if (err instanceof ApiError && Array.isArray(err.detail)) {
    return err.detail.map((e) => `${fieldOf(e)}: ${e.msg ?? ""}`).join("; ");
  }
  return String(err.message || err);
}

// --- toasts, banner, pills ---------------------------------------------------------------------------
function toast(title, body = "", kind = "") {
  const t = el("div", { class: `toast ${kind}`, role: kind === "err" ? "alert" : "status" }, el("b", { text: title }));
  if (body) t.append(typeof body === "string" ? document.createTextNode(body) : body);
  $("#toasts").append(t);
  setTimeout(() => t.remove(), kind === "err" ? 9000 : 4500);
}

function setBanner(text, bad = false) {
  const b = $("#banner");
  if (!text) { b.hidden = true; b.textContent = ""; return; }
  b.replaceChildren(el("span", { class: "spinner", "aria-hidden": "true" }), el("span", { text }));
  b.classList.toggle("bad", bad);
  b.hidden = false;
}

function markServer(up) {
  if (state.serverUp === up) return;
  const back = up && state.serverUp === false;
  state.serverUp = up;
  if (back && state.selected && state.wsTimer) { // the server is back: retry the stream now
    clearTimeout(state.wsTimer);
    openStream(state.selected);
  }
  const pill = $("#server-pill");
  pill.className = `pill ${up ? "pill-ok" : "pill-bad"}`;
  pill.textContent = up ? "API online" : "API offline";
  refreshBanner();
}

function refreshBanner() {
  if (state.serverUp === false) {
    setBanner("Server unreachable: disconnected, reconnecting…", true);
  } else if (state.selected && !state.wsEnded && state.ws === null && state.wsTimer !== null) {
    setBanner(`Live stream disconnected, reconnecting in ${Math.round(state.wsRetryMs / 1000)} s…`);
  } else {
    setBanner("");
  }
}

let keyToastAt = 0;
function needKey(missing) {
  const box = $("#apikey-box");
  box.hidden = false;
  box.classList.toggle("needs", missing);
  if (missing && performance.now() - keyToastAt > 30000) { // not on every poll
    keyToastAt = performance.now();
    toast("API key needed", state.key ? "The API key was refused: check it at the top right." : "This server needs an API key: enter it at the top right.", "err");
  }
}

// --- formatting --------------------------------------------------------------------------------------
const fmt = (x, d = 1) => (x === null || x === undefined || !Number.isFinite(x) ? "—" : x.toFixed(d));
function fmtDur(s) {
  if (s === null || !Number.isFinite(s)) return "—";
  if (s < 0) s = 0;
  if (s < 60) return `${s.toFixed(0)} s`;
  if (s < 3600) return `${Math.floor(s / 60)}m ${String(Math.floor(s % 60)).padStart(2, "0")}s`;
  return `${Math.floor(s / 3600)}h ${String(Math.floor((s % 3600) / 60)).padStart(2, "0")}m`;
}
/** JSON with numbers cut to 4 significant digits (for showing edits). */
const compactJson = (obj) => JSON.stringify(obj, (k, v) => (typeof v === "number" && !Number.isInteger(v) ? +v.toPrecision(4) : v));
function fmtCost(h) {
  if (h === null || h === undefined || !Number.isFinite(h)) return "—";
  return Math.abs(h) >= 1e5 ? h.toExponential(4) : h.toFixed(1);
}
const shortId = (id) => id.slice(0, 8);

/** Axis tick labels: plain numbers, or a shared power of ten with just enough digits to tell ticks apart. */
function sciTicks(vals) {
  const finite = vals.filter((v) => v !== null && Number.isFinite(v));
  const top = Math.max(...finite.map(Math.abs), 0);
  if (top < 1e5) return vals.map((v) => (v === null ? "" : String(+v.toPrecision(6))));
  const e = Math.floor(Math.log10(top));
  const step = finite.length > 1 ? Math.abs(finite[1] - finite[0]) / 10 ** e : 1;
  const digits = Math.min(6, Math.max(0, Math.ceil(-Math.log10(step || 1))));
  return vals.map((v) => (v === null ? "" : `${(v / 10 ** e).toFixed(digits)}e${e}`));
}

// --- presets and the new-run form --------------------------------------------------------------------
async function loadPresets() {
  const data = await api("/api/presets");
  state.presets = data.items || [];
  const sel = $("#preset");
  sel.replaceChildren(...state.presets.map((p) => el("option", { value: p.name, text: `${p.name} · ${p.n_vehicles} boats` })));
  const paper = state.presets.find((p) => p.name === "paper");
  if (paper) sel.value = "paper";
  showPresetDesc();
}

function showPresetDesc() {
  const p = state.presets.find((x) => x.name === $("#preset").value);
  $("#preset-desc").textContent = p ? `${p.description} (${p.n_stations} stations, ${p.duration_s} s)` : "";
}

async function presetScenario(name) {
  if (!state.presetScenario.has(name)) state.presetScenario.set(name, await api(`/api/presets/${encodeURIComponent(name)}`));
  return state.presetScenario.get(name);
}

function setSource(source) {
  state.source = source;
  for (const b of document.querySelectorAll(".seg")) {
    const on = b.dataset.source === source;
    b.classList.toggle("active", on);
    b.setAttribute("aria-selected", String(on));
  }
  $(".source-preset").hidden = source !== "preset";
  $(".source-scenario").hidden = source !== "scenario";
}

async function submitNewRun(ev) {
  ev.preventDefault();
  const errBox = $("#new-run-error");
  errBox.hidden = true;
  $("#scenario-json").classList.remove("invalid");
  const body = { mode: $("#mode").value, speed: Number($("#speed").value || 0) };
  if (state.source === "preset") {
    body.preset = $("#preset").value;
  } else {
    const text = $("#scenario-json").value.trim();
    if (!text) {
      errBox.replaceChildren(el("b", { text: "Paste a scenario or upload a file first." }));
      errBox.hidden = false;
      return;
    }
    try {
      body.scenario = JSON.parse(text);
    } catch (err) {
      errBox.replaceChildren(el("b", { text: "The scenario is not valid JSON" }), el("div", { text: String(err.message) }));
      errBox.hidden = false;
      $("#scenario-json").classList.add("invalid");
      return;
    }
  }
  const btn = $("#start-run");
  btn.disabled = true;
  try {
    const run = await api("/api/runs", { method: "POST", body });
    if (body.scenario) state.runScenario.set(run.id, body.scenario);
    toast("Run started", `${run.name} · ${shortId(run.id)} (${run.mode})`, "ok");
    await refreshRuns();
    selectRun(run.id);
  } catch (err) {
    errBox.replaceChildren(errorNode(err, "Run refused: "));
    errBox.hidden = false;
    if (state.source === "scenario") $("#scenario-json").classList.add("invalid");
  } finally {
    btn.disabled = false;
  }
}

// --- runs list ---------------------------------------------------------------------------------------
async function refreshRuns() {
  let data;
  try {
    data = await api("/api/runs?limit=50");
  } catch (err) {
    if (err.status === 401) $("#runs-count").textContent = "API key needed";
    return;
  }
  state.runs = data.items || [];
  renderRuns(data.total ?? state.runs.length);
  if (state.selected) {
    const run = state.runs.find((r) => r.id === state.selected);
    if (run) renderRunHead(run);
  }
}

function renderRuns(total) {
  const ul = $("#runs");
  $("#runs-empty").hidden = state.runs.length > 0;
  $("#runs-count").textContent = total ? `${total} total` : "";
  ul.replaceChildren(
    ...state.runs.map((r) => {
      const pct = r.duration_s ? Math.min(100, (100 * r.sim_time_s) / r.duration_s) : 0;
      const li = el(
        "li",
        { class: `run-item${r.id === state.selected ? " selected" : ""}`, "data-run": r.id, tabindex: "0", onclick: () => selectRun(r.id) },
        el("span", { class: "run-name", text: `${r.name} · ${shortId(r.id)}` }),
        el("span", { class: `badge st-${r.status}`, text: r.status }),
        el("div", { class: "run-meta" }, el("span", { text: `${r.mode} · ×${r.speed}` }), el("span", { class: "mono", text: `${fmt(r.sim_time_s, 0)} / ${fmt(r.duration_s, 0)} s` })),
        el("div", { class: "mini-progress" }, el("div", { style: `width:${pct}%` })),
      );
      li.addEventListener("keydown", (e) => { if (e.key === "Enter") selectRun(r.id); });
      const del = el("button", { class: "del", title: "Delete run", "aria-label": `Delete run ${shortId(r.id)}`, text: "✕" });
      del.addEventListener("click", async (e) => {
        e.stopPropagation();
        if (!confirm(`Delete run ${r.name} · ${shortId(r.id)} and its log?`)) return;
        try {
          await api(`/api/runs/${r.id}`, { method: "DELETE" });
          if (state.selected === r.id) selectRun(null);
          refreshRuns();
        } catch (err) { toast("Delete refused", errorText(err), "err"); }
      });
      li.querySelector(".run-meta").append(del);
      return li;
    }),
  );
}

// --- selecting a run -------------------------------------------------------------------------------------
function selectRun(id) {
  if (state.selected === id && id !== null) return;
  closeStream();
  state.selected = id;
  state.last = null;
  state.frames = 0;
  state.events = new Map();
  state.nVehicles = -1;
  state.hist = null;
  destroyPlots();
  $("#vehicles").replaceChildren();
  $("#events").replaceChildren();
  $("#edits").replaceChildren();
  $("#gain-result").hidden = true;
  history.replaceState(null, "", `${location.search}${id ? `#run=${id}` : "#"}`);
  for (const li of document.querySelectorAll(".run-item")) li.classList.toggle("selected", li.dataset.run === id);
  $("#no-run").hidden = !!id;
  $("#run-view").hidden = !id;
  if (!id) return;
  const run = state.runs.find((r) => r.id === id);
  if (run) {
    renderRunHead(run);
    $("#run-speed").value = run.speed;
    if (!state.runScenario.has(id) && state.presets.some((p) => p.name === run.name)) {
      presetScenario(run.name).then((s) => { if (!state.runScenario.has(id)) state.runScenario.set(id, s); fillGains(); }).catch(() => {});
    }
  }
  fillGains();
  setViewer(id);
  loadDetail(id);
  openStream(id);
}

async function loadDetail(id) {
  try {
    const d = await api(`/api/runs/${id}`);
    if (state.selected !== id) return;
    for (const e of d.events || []) addEvent(e);
    renderEvents();
    renderRunHead(d);
    if (!ACTIVE.has(d.status) && d.metrics && Object.keys(d.metrics).length) {
      $("#stat-h").textContent = fmtCost(d.metrics.H);
      $("#stat-t").textContent = `${fmt(d.sim_time_s, 1)} s`;
    }
  } catch (err) {
    toast("Could not load the run", errorText(err), "err");
  }
}

function renderRunHead(run) {
  $("#run-name").textContent = run.name;
  $("#run-id").textContent = run.id;
  const st = $("#run-status");
  st.textContent = run.status;
  st.className = `badge st-${run.status}`;
  const live = run.mode === "live";
  $("#btn-pause").disabled = !(live && run.status === "running");
  $("#btn-resume").disabled = !(live && run.status === "paused");
  $("#btn-stop").disabled = !ACTIVE.has(run.status);
  $("#gain-apply").disabled = !(live && ACTIVE.has(run.status));
  if (!state.last) {
    $("#stat-t").textContent = `${fmt(run.sim_time_s, 1)} s`;
    $("#run-progress").style.width = `${run.duration_s ? Math.min(100, (100 * run.sim_time_s) / run.duration_s) : 0}%`;
  }
  state.runDuration = run.duration_s;
  if (run.error) $("#stat-modes").textContent = run.error;
}

function setViewer(id) {
  const port = state.config && state.config.viser_port;
  const frame = $("#viser");
  if (!port || VIEWER_OFF) {
    frame.hidden = true;
    $("#viser-off").hidden = false;
    if (port) $("#viser-off").textContent = "3D view off (?viewer=off in the address).";
    $("#viser-open").hidden = true;
    return;
  }
  const host = location.hostname || "127.0.0.1";
  const hostPort = `${host.includes(":") ? `[${host}]` : host}:${port}`;
  const wsScheme = location.protocol === "https:" ? "wss" : "ws";
  const url = `/viser/?${state.key ? `api_key=${encodeURIComponent(state.key)}&` : ""}websocket=${encodeURIComponent(`${wsScheme}://${location.host}/viser/run/${id}${state.key ? `?api_key=${encodeURIComponent(state.key)}` : ""}`)}&darkMode`;
  frame.hidden = false;
  $("#viser-off").hidden = true;
  $("#viser-open").hidden = false;
  $("#viser-open").href = url;
  if (frame.dataset.run !== id) {
    frame.dataset.run = id;
    frame.src = url;
  }
}

// --- the stream --------------------------------------------------------------------------------------
function closeStream() {
  if (state.wsTimer) { clearTimeout(state.wsTimer); state.wsTimer = null; }
  if (state.ws) {
    const ws = state.ws;
    state.ws = null;
    ws.onclose = null;
    ws.close();
  }
  state.wsEnded = false;
  state.wsRetryMs = 1000;
  setStreamPill("—", "pill-wait");
  refreshBanner();
}

function setStreamPill(text, cls) {
  const p = $("#stream-pill");
  p.textContent = `stream: ${text}`;
  p.className = `pill ${cls}`;
}

function openStream(id) {
  state.wsTimer = null;
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const q = state.key ? `?api_key=${encodeURIComponent(state.key)}` : "";
  const ws = new WebSocket(`${scheme}://${location.host}/api/runs/${id}/stream${q}`);
  state.ws = ws;
  setStreamPill("connecting", "pill-wait");
  ws.onopen = () => {
    if (state.ws !== ws) return;
    state.wsRetryMs = 1000;
    setStreamPill("live", "pill-ok");
    refreshBanner();
  };
  ws.onmessage = (msg) => {
    if (state.ws !== ws) return;
    let data;
    try { data = JSON.parse(msg.data); } catch { return; }
    if (data.type === "frame") onFrame(data);
    else if (data.type === "end") {
      state.wsEnded = true;
      setStreamPill(`ended (${data.status})`, "pill-wait");
      refreshRuns();
    }
  };
  ws.onclose = (ev) => {
    if (state.ws !== ws) return;
    state.ws = null;
    if (state.wsEnded || state.selected !== id) { refreshBanner(); return; }
    if (ev.code === 4404) { setStreamPill("unknown run", "pill-bad"); return; }
    if (ev.code === 1008 && state.config && state.config.auth_required) needKey(true);
    setStreamPill("disconnected", "pill-bad");
    state.wsTimer = setTimeout(() => openStream(id), state.wsRetryMs);
    refreshBanner();
    state.wsRetryMs = Math.min(state.wsRetryMs * 2, 5000);
  };
}

function onFrame(f) {
  if (f.run_id && f.run_id !== state.selected) return;
  state.last = f;
  state.frames += 1;
  record(f);
  for (const e of f.events || []) addEvent(e);
  scheduleRender();
}

// --- history and estimates -------------------------------------------------------------------------------
function record(f) {
  const n = f.vehicles.length;
  if (!state.hist || state.hist.n !== n) {
    state.hist = { n, ids: f.vehicles.map((v) => v.id), t: [], E: Array.from({ length: n }, () => []), H: [], stride: 1, count: 0 };
    destroyPlots();
  }
  const h = state.hist;
  const last = h.t.length ? h.t[h.t.length - 1] : -Infinity;
  if (f.t_s < last) { // the run was restarted or replayed: start over
    state.hist = null;
    return record(f);
  }
  if (f.t_s === last) return;
  h.count += 1;
  if (h.count % h.stride !== 0) return;
  h.t.push(f.t_s);
  f.vehicles.forEach((v, i) => h.E[i].push(v.E));
  h.H.push(f.H ?? null);
  if (h.t.length > MAX_POINTS) { // keep every other sample, and from now on record half as often
    const keep = (_, k) => k % 2 === 0;
    h.t = h.t.filter(keep);
    h.E = h.E.map((a) => a.filter(keep));
    h.H = h.H.filter(keep);
    h.stride *= 2;
  }
}

/** Observed dE/dt (mV/s) of vehicle i over the last ~30 s of simulated time, or null. */
function slope(i) {
  const h = state.hist;
  if (!h || h.t.length < 3) return null;
  const k1 = h.t.length - 1;
  let k0 = k1;
  while (k0 > 0 && h.t[k1] - h.t[k0 - 1] <= 30) k0 -= 1;
  const dt = h.t[k1] - h.t[k0];
  return dt >= 3 ? (h.E[i][k1] - h.E[i][k0]) / dt : null;
}

function batteryParams() {
  const s = state.runScenario.get(state.selected);
  const b = (s && s.battery) || {};
  return {
    discharge: b.discharge_mv_per_s ?? DEFAULT_DISCHARGE_MV_PER_S,
    charge: b.charge_mv_per_s ?? null,
    vRet: b.return_speed_m_per_s ?? DEFAULT_RETURN_SPEED_M_PER_S,
  };
}

// --- rendering --------------------------------------------------------------------------------------------
function scheduleRender() {
  if (state.renderPending) return;
  state.renderPending = true;
  requestAnimationFrame(() => {
    state.renderPending = false;
    const now = performance.now();
    if (now - state.lastCardRender < 200) { // at most 5 Hz of DOM updates
      setTimeout(scheduleRender, 200 - (now - state.lastCardRender));
      return;
    }
    state.lastCardRender = now;
    renderFrame();
  });
}

function renderFrame() {
  const f = state.last;
  if (!f) return;
  $("#stat-t").textContent = `${fmt(f.t_s, 1)} s`;
  $("#stat-h").textContent = fmtCost(f.H);
  if (state.runDuration) $("#run-progress").style.width = `${Math.min(100, (100 * f.t_s) / state.runDuration)}%`;
  const counts = {};
  for (const v of f.vehicles) counts[v.mode] = (counts[v.mode] || 0) + 1;
  $("#stat-modes").textContent = Object.entries(counts).map(([m, c]) => `${c} ${MODE_LABEL[m] || m}`).join(" · ") || "—";
  if (f.status) {
    const st = $("#run-status");
    if (st.textContent !== f.status) { st.textContent = f.status; st.className = `badge st-${f.status}`; }
  }
  renderVehicles(f);
  renderPlots();
  renderEvents();
  renderEdits(f);
}

function renderVehicles(f) {
  const box = $("#vehicles");
  const n = f.vehicles.length;
  if (state.nVehicles !== n) {
    state.nVehicles = n;
    box.replaceChildren(
      ...f.vehicles.map((v, i) =>
        el("article", { class: "vehicle", "data-vehicle": v.id, style: `--vc:${vehicleColor(i)}` },
          el("div", { class: "v-head" },
            el("span", {}, el("span", { class: "v-id", text: v.id }), el("span", { class: "v-low", text: "LOWEST" })),
            el("span", { class: "mode" })),
          el("div", { class: "v-pct" }, el("span", { class: "pct" }), el("small", { text: " %" })),
          el("div", { class: "battery", role: "meter", "aria-label": `${v.id} battery`, "aria-valuemin": "0", "aria-valuemax": "100" }, el("div")),
          el("dl", {},
            el("dt", { text: "E" }), el("dd", { class: "e" }),
            el("dt", { text: "margin h_en" }), el("dd", { class: "hen" }),
            el("dt", { text: "to empty" }), el("dd", { class: "tte" }),
            el("dt", { text: "to station" }), el("dd", { class: "tts" })))),
    );
    $("#fleet-summary").textContent = `${n} vehicles`;
  }
  const bat = f.battery || { e_min_mv: 3000, e_max_mv: 4200 };
  const span = Math.max(bat.e_max_mv - bat.e_min_mv, 1e-9);
  const bp = batteryParams();
  let lowest = -1;
  f.vehicles.forEach((v, i) => { if (lowest < 0 || v.E < f.vehicles[lowest].E) lowest = i; });
  const cards = box.children;
  f.vehicles.forEach((v, i) => {
    const card = cards[i];
    if (!card) return;
    const pct = Math.max(0, Math.min(100, (100 * (v.E - bat.e_min_mv)) / span));
    card.classList.toggle("lowest", i === lowest);
    card.querySelector(".pct").textContent = pct.toFixed(1);
    const meter = card.querySelector(".battery");
    meter.setAttribute("aria-valuenow", pct.toFixed(1));
    meter.classList.toggle("red", v.h_en <= H_EN_RED_MV);
    meter.classList.toggle("amber", v.h_en > H_EN_RED_MV && v.h_en < H_EN_AMBER_MV);
    meter.firstChild.style.width = `${pct}%`;
    const badge = card.querySelector(".mode");
    badge.textContent = MODE_LABEL[v.mode] || v.mode;
    badge.className = `mode mode-${v.mode}`;
    card.querySelector(".e").textContent = `${v.E.toFixed(0)} mV`;
    card.querySelector(".hen").textContent = `${v.h_en.toFixed(1)} mV`;
    const s = slope(i);
    let tte;
    if (v.mode === "CHARGE") {
      const rate = s !== null && s > 0 ? s : bp.charge;
      tte = rate ? `full in ${fmtDur((bat.e_max_mv - v.E) / rate)}` : "charging";
    } else {
      const rate = s !== null && s < -1e-6 ? -s : bp.discharge;
      tte = `≈ ${fmtDur((v.E - bat.e_min_mv) / rate)}`;
    }
    card.querySelector(".tte").textContent = tte;
    const st = v.station || [NaN, NaN];
    const d = Math.hypot(v.x - st[0], v.y - st[1]);
    card.querySelector(".tts").textContent = v.mode === "CHARGE" ? "docked" : `≈ ${fmtDur(d / bp.vRet)}`;
  });
}

// --- charts -------------------------------------------------------------------------------------------
function destroyPlots() {
  for (const k of Object.keys(state.plots)) {
    if (state.plots[k]) state.plots[k].destroy();
    state.plots[k] = null;
  }
}

const axisStyle = { stroke: "#8ea4bd", grid: { stroke: "rgba(142,164,189,.12)", width: 1 }, ticks: { stroke: "rgba(142,164,189,.25)", width: 1 } };

function makePlots() {
  const h = state.hist;
  const bw = $("#chart-battery").clientWidth || 500;
  const cw = $("#chart-cost").clientWidth || 500;
  const tAxis = { ...axisStyle, label: "t (s)", labelSize: 18, size: 36 };
  state.plots.battery = new uPlot(
    {
      width: bw, height: 250,
      legend: { show: h.n <= 12 },
      cursor: { drag: { x: true, y: false } },
      scales: { x: { time: false } },
      axes: [tAxis, { ...axisStyle, size: 52 }],
      series: [{ label: "t (s)" }, ...h.ids.map((id, i) => ({ label: id, stroke: vehicleColor(i), width: 1.6, points: { show: false } }))],
    },
    [h.t, ...h.E],
    $("#chart-battery"),
  );
  state.plots.cost = new uPlot(
    {
      width: cw, height: 250,
      legend: { show: false },
      scales: { x: { time: false } },
      axes: [tAxis, { ...axisStyle, size: 74, values: (u, vals) => sciTicks(vals) }],
      series: [{ label: "t (s)" }, { label: "H", stroke: "#26c6da", width: 2, fill: "rgba(38,198,218,.10)", points: { show: false } }],
    },
    [h.t, h.H],
    $("#chart-cost"),
  );
}

function renderPlots() {
  const h = state.hist;
  if (!h || h.t.length < 1 || typeof uPlot === "undefined") return;
  if (!state.plots.battery) makePlots();
  state.plots.battery.setData([h.t, ...h.E]);
  state.plots.cost.setData([h.t, h.H]);
}

const resizer = new ResizeObserver(() => {
  const pairs = [["battery", "#chart-battery"], ["cost", "#chart-cost"]];
  for (const [k, sel] of pairs) {
    const p = state.plots[k];
    const w = $(sel).clientWidth;
    if (p && w && Math.abs(p.width - w) > 2) p.setSize({ width: w, height: 250 });
  }
});

// --- events and edits ----------------------------------------------------------------------------------
function addEvent(e) {
  const key = `${e.t_s}|${e.kind}|${e.vehicle}|${e.to ?? ""}|${e.message ?? ""}`;
  if (!state.events.has(key)) state.events.set(key, e);
}

let renderedEvents = -1;
function renderEvents() {
  if (state.events.size === renderedEvents) return;
  renderedEvents = state.events.size;
  const list = [...state.events.values()].sort((a, b) => b.t_s - a.t_s).slice(0, 300);
  $("#events-count").textContent = `${state.last ? state.last.n_events ?? list.length : list.length} total`;
  $("#events").replaceChildren(
    ...list.map((e) => {
      let text = e.message || "";
      if (!text && e.kind === "mode") text = `${e.vehicle}: ${MODE_LABEL[e.from] || e.from} → ${MODE_LABEL[e.to] || e.to}`;
      if (!text) text = `${e.kind}${e.vehicle ? ` (${e.vehicle})` : ""}`;
      const extra = e.energy_mv !== null && e.energy_mv !== undefined ? ` · ${e.energy_mv.toFixed(0)} mV` : "";
      return el("li", { class: `ev-${e.kind}` }, el("span", { class: "t", text: `${fmt(e.t_s, 1)} s` }), el("span", { text: text + extra }));
    }),
  );
  if (!list.length) $("#events").append(el("li", { class: "muted", text: "No events yet." }));
}

let renderedEdits = "";
function renderEdits(f) {
  const edits = f.edits || [];
  const key = `${f.n_edits}|${edits.length}`;
  if (key === renderedEdits) return;
  renderedEdits = key;
  $("#edits").replaceChildren(
    ...edits.slice().reverse().map((r) =>
      el("li", {}, el("span", { class: "t mono muted", text: `t = ${fmt(r.t_s, 2)} s  ` }), el("code", { text: compactJson(r.edit) }))),
  );
  if (!edits.length) $("#edits").append(el("li", { class: "muted", text: "No edits applied yet." }));
}

// --- live parameters -------------------------------------------------------------------------------------
function fillGains() {
  const s = state.runScenario.get(state.selected) || state.presetScenario.get("paper");
  const sel = $("#gain-name");
  const previous = sel.value;
  const options = [];
  if (s && s.gains) {
    for (const [group, values] of Object.entries(s.gains)) {
      for (const [name, value] of Object.entries(values)) options.push({ path: `${group}.${name}`, value });
    }
  }
  sel.replaceChildren(...options.map((o) => el("option", { value: o.path, "data-value": String(o.value), text: o.path })));
  if (options.some((o) => o.path === previous)) sel.value = previous;
  else if (options.some((o) => o.path === "guidance.k_q_m_per_s")) sel.value = "guidance.k_q_m_per_s";
  showGainValue();
}

function showGainValue() {
  const opt = $("#gain-name").selectedOptions[0];
  if (opt) $("#gain-value").value = opt.dataset.value;
}

async function patchParams(body, what) {
  const box = $("#gain-result");
  box.hidden = true;
  $("#gain-value").classList.remove("invalid");
  $("#run-speed").classList.remove("invalid");
  const id = state.selected;
  try {
    const res = await api(`/api/runs/${id}/params`, { method: "PATCH", body });
    if (res && res.scenario) {
      state.runScenario.set(id, res.scenario);
      fillGains();
    }
    box.className = "form-result ok";
    box.replaceChildren(el("b", { text: "Accepted: " }), el("code", { text: what }), document.createTextNode(" (applied at the next step, echoed below)"));
    box.hidden = false;
    toast("Edit accepted", what, "ok");
  } catch (err) {
    box.className = "form-result err";
    box.replaceChildren(errorNode(err, "Edit refused: "));
    box.hidden = false;
    return err;
  }
  return null;
}

async function submitGain(ev) {
  ev.preventDefault();
  const path = $("#gain-name").value;
  const raw = $("#gain-value").value;
  const value = Number(raw);
  if (!path) return;
  const [group, name] = path.split(".");
  // Send what was typed (an empty or non-numeric value reaches the server and is named in its 422).
  const body = { gains: { [group]: { [name]: raw === "" || Number.isNaN(value) ? raw : value } } };
  const err = await patchParams(body, `gains.${path} = ${raw}`);
  if (err) $("#gain-value").classList.add("invalid");
}

async function submitSpeed(ev) {
  ev.preventDefault();
  const raw = $("#run-speed").value;
  const err = await patchParams({ speed: raw === "" ? raw : Number(raw) }, `speed = ${raw}`);
  if (err) $("#run-speed").classList.add("invalid");
  else refreshRuns();
}

// --- run actions ----------------------------------------------------------------------------------------------
async function runAction(action) {
  const id = state.selected;
  if (!id) return;
  try {
    const run = await api(`/api/runs/${id}/${action}`, { method: "POST" });
    renderRunHead(run);
    toast(`Run ${run.status}`, `${run.name} · ${shortId(run.id)}`, "ok");
    refreshRuns();
  } catch (err) {
    toast(`${action} refused`, errorText(err), "err");
  }
}

async function downloadLog() {
  const id = state.selected;
  if (!id) return;
  const btn = $("#btn-log");
  btn.disabled = true;
  try {
    const res = await api(`/api/runs/${id}/log.mcap`, { raw: true });
    const blob = await res.blob();
    const url = URL.createObjectURL(blob);
    const a = el("a", { href: url, download: `${id}.mcap` });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
    toast("Log downloaded", `${id}.mcap · ${(blob.size / 1024).toFixed(0)} KiB`, "ok");
  } catch (err) {
    toast("No log to download", errorText(err), "err");
  } finally {
    btn.disabled = false;
  }
}

// --- health and start-up ----------------------------------------------------------------------------------------
async function pollHealth() {
  try {
    const res = await fetch("/api/health", { cache: "no-store" });
    markServer(res.ok);
    if (res.ok && state.selected && !state.ws && !state.wsTimer && !state.wsEnded) openStream(state.selected);
  } catch {
    markServer(false);
  }
  setTimeout(pollHealth, state.serverUp === false ? 1000 : HEALTH_POLL_MS); // faster while it is down
}

async function loadConfig() {
  try {
    state.config = await api("/api/config");
  } catch (err) {
    state.config = { viser_port: null, auth_required: false };
    return;
  }
  $("#version").textContent = state.config.version ? `v${state.config.version}` : "";
  if (state.config.auth_required) {
    $("#apikey-box").hidden = false;
    $("#apikey").value = state.key;
    $("#apikey-box").classList.toggle("needs", !state.key);
  }
}

function bind() {
  $("#new-run-form").addEventListener("submit", submitNewRun);
  $("#preset").addEventListener("change", showPresetDesc);
  for (const b of document.querySelectorAll(".seg")) b.addEventListener("click", () => setSource(b.dataset.source));
  $("#scenario-file").addEventListener("change", async (ev) => {
    const file = ev.target.files[0];
    if (!file) return;
    $("#scenario-json").value = await file.text();
    $("#scenario-json").classList.remove("invalid");
  });
  $("#scenario-from-preset").addEventListener("click", async () => {
    try {
      const s = await presetScenario($("#preset").value);
      $("#scenario-json").value = JSON.stringify(s, null, 2);
    } catch (err) { toast("Could not load the preset", errorText(err), "err"); }
  });
  $("#gain-form").addEventListener("submit", submitGain);
  $("#gain-name").addEventListener("change", showGainValue);
  $("#speed-form").addEventListener("submit", submitSpeed);
  $("#btn-pause").addEventListener("click", () => runAction("pause"));
  $("#btn-resume").addEventListener("click", () => runAction("resume"));
  $("#btn-stop").addEventListener("click", () => runAction("stop"));
  $("#btn-log").addEventListener("click", downloadLog);
  $("#apikey-save").addEventListener("click", () => {
    state.key = $("#apikey").value.trim();
    localStorage.setItem("rsv.apiKey", state.key);
    keyToastAt = 0;
    $("#apikey-box").classList.toggle("needs", !state.key);
    toast("API key set", "Used for every request and the stream.", "ok");
    init(true);
  });
  $("#apikey").addEventListener("keydown", (e) => { if (e.key === "Enter") $("#apikey-save").click(); });
  resizer.observe($("#chart-battery"));
  resizer.observe($("#chart-cost"));
}

async function init(again = false) {
  await loadConfig();
  try {
    await loadPresets();
    await presetScenario("paper").catch(() => null);
  } catch (err) {
    if (err.status !== 401) toast("Could not load presets", errorText(err), "err");
  }
  await refreshRuns();
  const m = location.hash.match(/run=([0-9a-f]+)/);
  if (m && !state.selected) selectRun(m[1]);
  else if (again && state.selected) { const id = state.selected; state.selected = null; selectRun(id); }
}

bind();
init();
setInterval(refreshRuns, RUNS_POLL_MS);
setTimeout(pollHealth, HEALTH_POLL_MS);
window.rsvDashboard = state; // for debugging and the browser tests
