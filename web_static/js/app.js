// RSV Coverage dashboard: runs (live from the WebSocket stream, any run reviewed from its log), saved plans
// and the plan editor (plan.js), alerts, edits via PATCH. Plain ES modules, no build step; charts by uPlot,
// maps by Leaflet (both vendored).

/* global uPlot */
import { $, el, api, hooks, ApiError, errorNode, errorText, toast, fmt, fmtDur, shortId } from "./common.js";
import { createMap, createFleetLayer, vehicleColor } from "./map2d.js";
import { initPlan, loadScenario, newFromPreset, openPlan, planState, planVisible } from "./plan.js";

export { vehicleColor };

// --- constants ------------------------------------------------------------------------------------------
const H_EN_WARN_MV = 60; // a margin below this is a warning (amber); below 0 the reserve is being used (red)
const MODE_LABEL = { COVER: "covering", RETURN: "returning", CHARGE: "charging", LEAVE: "leaving" };
const ACTIVE = new Set(["queued", "running", "paused"]);
const DEFAULT_DISCHARGE_MV_PER_S = 0.2; // BatterySpec defaults, used until the scenario is known
const DEFAULT_RETURN_SPEED_M_PER_S = 0.5;
const DEFAULT_TRIGGER_MV = 1.0;
const MAX_POINTS = 4000; // chart samples kept per live run (older ones are thinned)
const SERIES_POINTS = 1500; // samples asked for when reviewing a run
const TRAIL_S = 30;
const RUNS_POLL_MS = 2000;
const HEALTH_POLL_MS = 3000;
const H_UNIT = "m⁴ × density units (∫ |q − p_i|² φ(q) dq)";
// `?viewer=off` leaves the 3D view out (software-rendered WebGL is costly on small machines).
const VIEWER_OFF = new URLSearchParams(location.search).get("viewer") === "off";

// --- state ------------------------------------------------------------------------------------------
const state = {
  config: null,
  key: localStorage.getItem("rsv.apiKey") || "",
  presets: [],
  presetScenario: new Map(), // name -> Scenario JSON
  runScenario: new Map(), // run id -> current Scenario JSON (GET /api/runs/{id}/scenario, PATCH answers)
  runs: [],
  plans: [],
  selected: null,
  selectedRun: null,
  page: "runs",
  source: "preset",
  ws: null,
  wsRetryMs: 1000,
  wsTimer: null,
  wsEnded: false,
  serverUp: null,
  frames: 0,
  last: null, // latest stream frame
  shown: null, // the frame on screen (stream or review)
  hist: null, // chart history of the selected run {t, E, h_en, H, ...}
  H0: null,
  plots: { battery: null, margin: null, cost: null },
  events: new Map(),
  edits: [],
  renderPending: false,
  lastCardRender: 0,
  nVehicles: -1,
  trails: new Map(),
  invariants: null,
  view: "2d",
  rv: { mode: "live", t: 0, tEnd: 0, playing: false, speed: 10, inflight: false, queued: null, raf: 0, lastTick: 0, loaded: false },
  map: null,
  fleet: null,
};

hooks.key = () => state.key;
hooks.onServer = (up) => markServer(up);
hooks.onUnauthorized = () => needKey(true);

// --- banner, pills ------------------------------------------------------------------------------------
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
const compactJson = (obj) => JSON.stringify(obj, (k, v) => (typeof v === "number" && !Number.isInteger(v) ? +v.toPrecision(4) : v));
function fmtRaw(h) {
  if (h === null || h === undefined || !Number.isFinite(h)) return "—";
  return Math.abs(h) >= 1e5 ? h.toExponential(4) : h.toFixed(1);
}
function fmtWhen(iso) {
  const d = new Date(iso);
  const today = new Date().toDateString() === d.toDateString();
  const time = d.toLocaleTimeString([], { hour: "2-digit", minute: "2-digit" });
  return today ? time : `${d.toLocaleDateString([], { day: "numeric", month: "short" })} ${time}`;
}
function sciTicks(vals) {
  const finite = vals.filter((v) => v !== null && Number.isFinite(v));
  const top = Math.max(...finite.map(Math.abs), 0);
  if (top < 1e5) return vals.map((v) => (v === null ? "" : String(+v.toPrecision(6))));
  const e = Math.floor(Math.log10(top));
  const step = finite.length > 1 ? Math.abs(finite[1] - finite[0]) / 10 ** e : 1;
  const digits = Math.min(6, Math.max(0, Math.ceil(-Math.log10(step || 1))));
  return vals.map((v) => (v === null ? "" : `${(v / 10 ** e).toFixed(digits)}e${e}`));
}
function showH(H) {
  const box = $("#stat-h");
  if (H === null || H === undefined || !Number.isFinite(H)) { box.textContent = "—"; box.title = ""; return; }
  if (state.H0 === null || !Number.isFinite(state.H0)) state.H0 = H;
  box.textContent = state.H0 > 0 ? `${((100 * H) / state.H0).toFixed(1)} %` : fmtRaw(H);
  box.title = `H = ${fmtRaw(H)} ${H_UNIT}; initial H = ${fmtRaw(state.H0)}`;
}

// --- pages ---------------------------------------------------------------------------------------------
function showPage(page) {
  state.page = page;
  $("#plan-view").hidden = page !== "plan";
  $("#run-view").hidden = page !== "runs" || !state.selected;
  $("#no-run").hidden = page !== "runs" || !!state.selected;
  $("#nav-plan").toggleAttribute("aria-current", page === "plan");
  $("#nav-runs").toggleAttribute("aria-current", page === "runs");
  if (page === "plan") { $("#nav-plan").setAttribute("aria-current", "page"); planVisible(); } else $("#nav-runs").setAttribute("aria-current", "page");
  if (page === "plan") setView("2d"); // the 3D view stops rendering off the run page
}

async function openPlanPage({ id = null, scenario = null, name = "" } = {}) {
  await initPlan({
    onRun: async (run) => { await refreshRuns(); showPage("runs"); selectRun(run.id); },
    onSaved: () => refreshPlans(),
  });
  showPage("plan");
  if (id) {
    try { await openPlan(id); history.replaceState(null, "", `${location.search}#plan=${id}`); } catch (err) { toast("Could not open the plan", errorText(err), "err"); }
  } else if (scenario) {
    loadScenario(scenario, { name });
    history.replaceState(null, "", `${location.search}#plan`);
  } else if (!planState.sc) {
    await newFromPreset("paper");
    history.replaceState(null, "", `${location.search}#plan`);
  }
}

// --- presets and the new-run form --------------------------------------------------------------------
async function loadPresets() {
  const data = await api("/api/presets");
  state.presets = data.items || [];
  const sel = $("#preset");
  sel.replaceChildren(...state.presets.map((p) => el("option", { value: p.name, text: `${p.name} · ${p.n_vehicles} boats` })));
  const paper = state.presets.find((p) => p.name === "paper");
  if (paper) sel.value = "paper";
  $("#plan-new").replaceChildren(el("option", { value: "", text: "choose…" }), el("option", { value: "__blank__", text: "(blank: draw everything)" }), ...state.presets.map((p) => el("option", { value: p.name, text: p.name })));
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
  for (const b of document.querySelectorAll("#new-run .seg")) {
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
    toast("Run started", `${run.name} · ${shortId(run.id)} (${run.mode})`, "ok");
    await refreshRuns();
    showPage("runs");
    selectRun(run.id);
  } catch (err) {
    errBox.replaceChildren(errorNode(err, "Run refused: "));
    errBox.hidden = false;
    if (state.source === "scenario") $("#scenario-json").classList.add("invalid");
  } finally {
    btn.disabled = false;
  }
}

// --- saved plans list ------------------------------------------------------------------------------------
async function refreshPlans() {
  let data;
  try { data = await api("/api/scenarios?limit=100"); } catch { return; }
  state.plans = data.items || [];
  $("#plans-count").textContent = data.total ? `${data.total}` : "";
  $("#plans-empty").hidden = state.plans.length > 0;
  $("#plans").replaceChildren(...state.plans.map((p) => el("li", { class: "run-item plan-item", "data-plan": p.id },
    el("span", { class: "run-name", text: p.name }),
    el("span", { class: "muted small", text: `${p.n_vehicles} boats · ${p.n_stations} docks` }),
    el("div", { class: "run-meta" },
      el("span", { class: "small muted", text: `changed ${fmtWhen(p.updated)}` }),
      el("span", { class: "plan-buttons" },
        el("button", { class: "btn btn-small btn-ghost", type: "button", text: "Open", "aria-label": `Open plan ${p.name}`, onclick: () => openPlanPage({ id: p.id }) }),
        el("button", { class: "btn btn-small btn-ghost", type: "button", text: "Run", "aria-label": `Run plan ${p.name} live`, onclick: () => runPlanFromList(p, "live") }),
        el("button", { class: "btn btn-small btn-ghost", type: "button", text: "Batch", "aria-label": `Run plan ${p.name} as batch`, onclick: () => runPlanFromList(p, "batch") }))))));
}

async function runPlanFromList(plan, mode) {
  try {
    const run = await api("/api/runs", { method: "POST", body: { plan: plan.id, mode, speed: Number($("#speed").value || 5) } });
    toast("Run started", `${run.name} · ${shortId(run.id)} (${run.mode})`, "ok");
    await refreshRuns();
    showPage("runs");
    selectRun(run.id);
  } catch (err) { toast("Run refused", errorText(err), "err"); }
}

// --- runs list ---------------------------------------------------------------------------------------
async function refreshRuns() {
  const q = new URLSearchParams({ limit: "50" });
  const status = $("#runs-status").value;
  const search = $("#runs-search").value.trim();
  if (status) q.set("status", status);
  if (search) q.set("search", search);
  let data;
  try {
    data = await api(`/api/runs?${q}`);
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

function sourceText(r) {
  if (!r.source) return "uploaded scenario";
  const kind = r.source.split(":")[0];
  return `${kind === "run" ? "again from" : kind} ${r.source_name ?? ""}`.trim();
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
        { class: `run-item${r.id === state.selected ? " selected" : ""}`, "data-run": r.id, tabindex: "0", onclick: () => { showPage("runs"); selectRun(r.id); } },
        el("span", { class: "run-name", text: r.name, title: r.id }),
        el("span", { class: `badge st-${r.status}`, text: r.status }),
        el("div", { class: "run-meta" }, el("span", { class: "small", text: `${fmtWhen(r.created)} · ${r.mode} · ${sourceText(r)}` }), el("span", { class: "mono", text: `${fmt(r.sim_time_s, 0)} / ${fmt(r.duration_s, 0)} s` })),
        el("div", { class: "mini-progress" }, el("div", { style: `width:${pct}%` })),
      );
      li.addEventListener("keydown", (e) => { if (e.key === "Enter") { showPage("runs"); selectRun(r.id); } });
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
  stopPlay();
  state.selected = id;
  state.selectedRun = null;
  state.last = null;
  state.shown = null;
  state.frames = 0;
  state.events = new Map();
  state.edits = [];
  state.nVehicles = -1;
  state.hist = null;
  state.H0 = null;
  state.trails = new Map();
  state.invariants = null;
  state.rv = { ...state.rv, mode: "live", t: 0, tEnd: 0, playing: false, inflight: false, queued: null, loaded: false };
  destroyPlots();
  if (state.fleet) state.fleet.clear();
  $("#vehicles").replaceChildren();
  $("#events").replaceChildren();
  $("#edits").replaceChildren();
  $("#gain-result").hidden = true;
  $("#alert-banner").hidden = true;
  for (const s of ["#stat-sep", "#stat-land", "#stat-h"]) $(s).textContent = "—";
  history.replaceState(null, "", `${location.search}${id ? `#run=${id}` : "#"}`);
  for (const li of document.querySelectorAll(".run-item")) li.classList.toggle("selected", li.dataset.run === id);
  $("#no-run").hidden = !!id || state.page !== "runs";
  $("#run-view").hidden = !id || state.page !== "runs";
  if (!id) return;
  ensureRunMap();
  const run = state.runs.find((r) => r.id === id);
  if (run) {
    renderRunHead(run);
    $("#run-speed").value = run.speed;
  }
  fillGains();
  if (state.view === "3d") setViewer(id);
  loadScenarioOf(id);
  loadDetail(id);
  openStream(id);
}

async function loadScenarioOf(id) {
  try {
    const sc = await api(`/api/runs/${id}/scenario`);
    if (state.selected !== id) return;
    state.runScenario.set(id, sc);
    fillGains();
    if (state.fleet && !state.shown) state.fleet.update({ vehicles: [], cells: [], stations: sc.stations }, sc);
    else if (state.shown) state.fleet.update(state.shown, sc);
  } catch { /* shown when the run loads */ }
}

async function loadDetail(id) {
  try {
    const d = await api(`/api/runs/${id}`);
    if (state.selected !== id) return;
    state.selectedRun = d;
    for (const e of d.events || []) addEvent(e);
    state.edits = d.edits || [];
    renderEvents();
    renderEditList();
    renderRunHead(d);
    if (!ACTIVE.has(d.status)) {
      $("#stat-t").textContent = `${fmt(d.sim_time_s, 1)} s`;
      try {
        const summary = await api(`/api/runs/${id}/summary`);
        state.invariants = summary.invariants || null;
        renderInvariants(null);
      } catch { /* no summary (failed early) */ }
      if (d.has_log) loadReview(id, { startAt: "end" });
    } else if (d.mode === "batch") {
      setReviewMode("review");
    }
  } catch (err) {
    toast("Could not load the run", errorText(err), "err");
  }
}

function renderRunHead(run) {
  $("#run-name").textContent = run.name;
  $("#run-id").textContent = run.id;
  $("#run-source").textContent = `${sourceText(run)} · created ${fmtWhen(run.created)}`;
  const st = $("#run-status");
  st.textContent = run.status;
  st.className = `badge st-${run.status}`;
  const live = run.mode === "live";
  $("#btn-pause").disabled = !(live && run.status === "running");
  $("#btn-resume").disabled = !(live && run.status === "paused");
  $("#btn-stop").disabled = !ACTIVE.has(run.status);
  $("#gain-apply").disabled = !(live && ACTIVE.has(run.status));
  $("#rv-live").hidden = !(live && ACTIVE.has(run.status));
  if (!state.last && state.rv.mode === "live") {
    $("#stat-t").textContent = `${fmt(run.sim_time_s, 1)} s`;
    $("#run-progress").style.width = `${run.duration_s ? Math.min(100, (100 * run.sim_time_s) / run.duration_s) : 0}%`;
  }
  state.runDuration = run.duration_s;
  if (ACTIVE.has(run.status)) {
    state.rv.tEnd = Math.max(state.rv.tEnd, run.sim_time_s);
    $("#rv-slider").max = String(Math.max(state.rv.tEnd, 0.1));
    if (state.rv.mode === "live") $("#rv-slider").value = String(run.sim_time_s);
  }
  if (run.error) $("#stat-modes").textContent = run.error;
  // A run that ended while we watched: review it from its log.
  if (state.selectedRun && ACTIVE.has(state.selectedRun.status) && !ACTIVE.has(run.status) && run.id === state.selected) {
    state.selectedRun = { ...state.selectedRun, status: run.status };
    loadReview(run.id, { startAt: "keep" });
  }
}

// --- 2D map / 3D view tabs -------------------------------------------------------------------------------
function ensureRunMap() {
  if (state.map) return;
  state.map = createMap($("#run-map"));
  state.fleet = createFleetLayer(state.map);
}

function setView(view) {
  state.view = view;
  const is3d = view === "3d";
  $("#tab-2d").classList.toggle("active", !is3d);
  $("#tab-3d").classList.toggle("active", is3d);
  $("#tab-2d").setAttribute("aria-selected", String(!is3d));
  $("#tab-3d").setAttribute("aria-selected", String(is3d));
  $("#view-2d").hidden = is3d;
  $("#view-3d").hidden = !is3d;
  const frame = $("#viser");
  if (is3d && state.selected) {
    setViewer(state.selected);
  } else if (frame.dataset.run) { // hidden: unload it, so the 3D view does not render (nor cost CPU) off screen
    frame.dataset.run = "";
    frame.src = "about:blank";
  }
  if (!is3d && state.map) setTimeout(() => state.map.map.invalidateSize(), 0);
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
  if (f.status === "paused") setStreamPill("paused", "pill-warn");
  else if (f.status === "running") setStreamPill("live", "pill-ok");
  record(f);
  for (const e of f.events || []) addEvent(e);
  if (f.edits && f.n_edits > state.edits.length) mergeEdits(f.edits);
  state.rv.tEnd = Math.max(state.rv.tEnd, f.t_s);
  if (state.rv.mode === "live") {
    state.shown = withTrails(f);
    scheduleRender();
  } else {
    $("#rv-slider").max = String(state.rv.tEnd);
  }
}

function withTrails(f) {
  for (const v of f.vehicles) {
    let tr = state.trails.get(v.id);
    if (!tr) { tr = []; state.trails.set(v.id, tr); }
    const last = tr[tr.length - 1];
    if (!last || f.t_s - last[2] >= 0.5) tr.push([v.x, v.y, f.t_s]);
    while (tr.length && f.t_s - tr[0][2] > TRAIL_S) tr.shift();
  }
  const trails = {};
  for (const [id, tr] of state.trails) trails[id] = [...tr.map((p) => [p[0], p[1]]), ...(f.vehicles.filter((v) => v.id === id).map((v) => [v.x, v.y]))];
  return { ...f, trails };
}

// --- history and estimates -------------------------------------------------------------------------------
function record(f) {
  const n = f.vehicles.length;
  if (state.rv.loaded) return; // a reviewed (ended) run's charts come from its log
  if (!state.hist || state.hist.n !== n) {
    state.hist = { n, ids: f.vehicles.map((v) => v.id), t: [], E: Array.from({ length: n }, () => []), h_en: Array.from({ length: n }, () => []), H: [], stride: 1, count: 0 };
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
  f.vehicles.forEach((v, i) => { h.E[i].push(v.E); h.h_en[i].push(v.h_en); });
  h.H.push(f.H ?? null);
  if (state.H0 === null && f.H !== null && f.H !== undefined) state.H0 = f.H;
  if (h.t.length > MAX_POINTS) { // keep every other sample, and from now on record half as often
    const keep = (_, k) => k % 2 === 0;
    h.t = h.t.filter(keep);
    h.E = h.E.map((a) => a.filter(keep));
    h.h_en = h.h_en.map((a) => a.filter(keep));
    h.H = h.H.filter(keep);
    h.stride *= 2;
  }
}

/** d(series)/dt of vehicle i over the last ~30 s of history before time t (null if unknown). */
function slopeOf(series, i, t = Infinity) {
  const h = state.hist;
  if (!h || h.t.length < 3) return null;
  let k1 = h.t.length - 1;
  while (k1 > 0 && h.t[k1] > t) k1 -= 1;
  let k0 = k1;
  while (k0 > 0 && h.t[k1] - h.t[k0 - 1] <= 30) k0 -= 1;
  const dt = h.t[k1] - h.t[k0];
  const a = h[series][i];
  return dt >= 3 && a[k1] !== null && a[k0] !== null ? (a[k1] - a[k0]) / dt : null;
}

function runParams() {
  const s = state.runScenario.get(state.selected);
  const b = (s && s.battery) || {};
  const trigger = s && s.gains && s.gains.barrier ? s.gains.barrier.trigger_mv : DEFAULT_TRIGGER_MV;
  return {
    discharge: b.discharge_mv_per_s ?? DEFAULT_DISCHARGE_MV_PER_S,
    charge: b.charge_mv_per_s ?? null,
    vRet: b.return_speed_m_per_s ?? DEFAULT_RETURN_SPEED_M_PER_S,
    reserve: b.reserve_mv ?? 524,
    eMin: b.e_min_mv ?? 3000,
    trigger: trigger ?? DEFAULT_TRIGGER_MV,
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
  const f = state.shown;
  if (!f) return;
  $("#stat-t").textContent = `${fmt(f.t_s, 1)} s`;
  showH(f.H);
  if (state.runDuration) $("#run-progress").style.width = `${Math.min(100, (100 * f.t_s) / state.runDuration)}%`;
  const counts = {};
  for (const v of f.vehicles) counts[v.mode] = (counts[v.mode] || 0) + 1;
  $("#stat-modes").textContent = Object.entries(counts).map(([m, c]) => `${c} ${MODE_LABEL[m] || m}`).join(" · ") || "—";
  if (f.status && state.rv.mode === "live") {
    const st = $("#run-status");
    if (st.textContent !== f.status) { st.textContent = f.status; st.className = `badge st-${f.status}`; }
  }
  if (state.rv.mode === "live") {
    $("#rv-slider").max = String(Math.max(state.rv.tEnd, 0.1));
    $("#rv-slider").value = String(f.t_s);
    $("#rv-time").textContent = `${fmt(f.t_s, 1)} / ${fmt(state.rv.tEnd, 1)} s`;
  }
  renderInvariants(f);
  renderVehicles(f);
  if (state.fleet && state.view === "2d") state.fleet.update(f, state.runScenario.get(state.selected));
  renderPlots();
  renderEvents();
  if (f.edits && state.rv.mode === "live") renderEditList();
}

function minSeparation(vehicles) {
  let best = Infinity;
  for (let i = 0; i < vehicles.length; i++) for (let j = i + 1; j < vehicles.length; j++) {
    const d = Math.hypot(vehicles[i].x - vehicles[j].x, vehicles[i].y - vehicles[j].y);
    if (d < best) best = d;
  }
  return Number.isFinite(best) ? best : null;
}

function renderInvariants(f) {
  // From the frame when it carries them, else the summary's invariants, else computed here (separation).
  const inv = state.invariants || {};
  const sep = f && f.min_separation_m !== undefined ? f.min_separation_m : f ? minSeparation(f.vehicles) : inv.min_separation_m;
  const land = f && f.max_outside_m !== undefined ? f.max_outside_m : inv.max_outside_m;
  $("#stat-sep").textContent = sep === null || sep === undefined ? "—" : `${fmt(sep, 2)} m`;
  $("#stat-sep").title = f ? "closest pair of boats now" : "smallest over the run";
  $("#stat-land").textContent = land === null || land === undefined ? "—" : `${fmt(land, 2)} m`;
  $("#stat-land").title = "deepest a boat has been outside the water (0 = never)";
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
            el("dt", { text: "to forced return" }), el("dd", { class: "tte" }),
            el("dt", { text: "to dock" }), el("dd", { class: "tts" })))),
    );
    $("#fleet-summary").textContent = `${n} vehicles`;
  }
  const bat = f.battery || { e_min_mv: 3000, e_max_mv: 4200 };
  const span = Math.max(bat.e_max_mv - bat.e_min_mv, 1e-9);
  const bp = runParams();
  let lowest = -1;
  const danger = [], warn = [];
  f.vehicles.forEach((v, i) => { if (lowest < 0 || v.E < f.vehicles[lowest].E) lowest = i; });
  const cards = box.children;
  f.vehicles.forEach((v, i) => {
    const card = cards[i];
    if (!card) return;
    const pct = Math.max(0, Math.min(100, (100 * (v.E - bat.e_min_mv)) / span));
    card.classList.toggle("lowest", i === lowest);
    const isDanger = v.h_en < 0, isWarn = !isDanger && v.h_en < H_EN_WARN_MV && v.mode !== "CHARGE";
    if (isDanger) danger.push(v); else if (isWarn) warn.push(v);
    card.classList.toggle("alert-danger", isDanger);
    card.classList.toggle("alert-warn", isWarn);
    card.querySelector(".pct").textContent = pct.toFixed(1);
    const meter = card.querySelector(".battery");
    meter.setAttribute("aria-valuenow", pct.toFixed(1));
    meter.classList.toggle("red", isDanger);
    meter.classList.toggle("amber", isWarn);
    meter.firstChild.style.width = `${pct}%`;
    const badge = card.querySelector(".mode");
    badge.textContent = MODE_LABEL[v.mode] || v.mode;
    badge.className = `mode mode-${v.mode}`;
    card.querySelector(".e").textContent = `${v.E.toFixed(0)} mV`;
    card.querySelector(".hen").textContent = `${v.h_en.toFixed(1)} mV`;
    let tfr;
    if (v.mode === "CHARGE") {
      const s = slopeOf("E", i, f.t_s);
      const rate = s !== null && s > 0 ? s : bp.charge;
      tfr = rate ? `charging, full in ${fmtDur((bat.e_max_mv - v.E) / rate)}` : "charging";
    } else if (v.mode === "RETURN") {
      tfr = "returning now";
    } else {
      // The forced return comes when h_en reaches the trigger; h_en falls at least at K_dis (more moving away).
      const s = slopeOf("h_en", i, f.t_s);
      const rate = s !== null && s < -1e-6 ? -s : bp.discharge;
      tfr = v.h_en <= bp.trigger ? "now" : `≈ ${fmtDur((v.h_en - bp.trigger) / rate)}`;
    }
    card.querySelector(".tte").textContent = tfr;
    const st = v.station || [NaN, NaN];
    const d = Math.hypot(v.x - st[0], v.y - st[1]);
    card.querySelector(".tts").textContent = v.mode === "CHARGE" ? "docked" : `≈ ${fmtDur(d / bp.vRet)}`;
  });
  renderAlerts(danger, warn);
}

function renderAlerts(danger, warn) {
  const box = $("#alert-banner");
  if (!danger.length && !warn.length) { box.hidden = true; box.textContent = ""; return; }
  const parts = [];
  if (danger.length) parts.push(`${danger.map((v) => v.id).join(", ")} below the energy reserve (h_en ${danger.map((v) => v.h_en.toFixed(1)).join(", ")} mV)`);
  if (warn.length) parts.push(`${warn.map((v) => v.id).join(", ")} low energy margin (h_en < ${H_EN_WARN_MV} mV)`);
  box.className = `alert-banner ${danger.length ? "danger" : "warn"}`;
  box.replaceChildren(el("b", { text: danger.length ? "Energy alert: " : "Energy warning: " }), el("span", { text: parts.join(" · ") }));
  box.hidden = false;
}

// --- charts -------------------------------------------------------------------------------------------
function destroyPlots() {
  for (const k of Object.keys(state.plots)) {
    if (state.plots[k]) state.plots[k].destroy();
    state.plots[k] = null;
  }
}

const axisStyle = { stroke: "#8ea4bd", grid: { stroke: "rgba(142,164,189,.12)", width: 1 }, ticks: { stroke: "rgba(142,164,189,.25)", width: 1 } };

/** A uPlot plugin: horizontal reference lines [{y, color, label}] and the review cursor at state.rv.t. */
function guides(lines) {
  return {
    hooks: {
      draw: [(u) => {
        const ctx = u.ctx;
        ctx.save();
        ctx.lineWidth = 1.5 * devicePixelRatio;
        ctx.font = `${11 * devicePixelRatio}px sans-serif`;
        for (const g of lines()) {
          const y = u.valToPos(g.y, "y", true);
          if (!Number.isFinite(y) || y < u.bbox.top || y > u.bbox.top + u.bbox.height) continue;
          ctx.strokeStyle = g.color;
          ctx.fillStyle = g.color;
          ctx.setLineDash([6 * devicePixelRatio, 4 * devicePixelRatio]);
          ctx.beginPath(); ctx.moveTo(u.bbox.left, y); ctx.lineTo(u.bbox.left + u.bbox.width, y); ctx.stroke();
          ctx.fillText(g.label, u.bbox.left + 4 * devicePixelRatio, y - 3 * devicePixelRatio);
        }
        if (state.rv.mode === "review") {
          const x = u.valToPos(state.rv.t, "x", true);
          ctx.setLineDash([]);
          ctx.strokeStyle = "#7fe3ee";
          ctx.beginPath(); ctx.moveTo(x, u.bbox.top); ctx.lineTo(x, u.bbox.top + u.bbox.height); ctx.stroke();
        }
        ctx.restore();
      }],
    },
  };
}

function hPct(h) {
  return h.H.map((v) => (v === null || !state.H0 ? null : (100 * v) / state.H0));
}

function makePlots() {
  const h = state.hist;
  const width = (sel) => $(sel).clientWidth || 420;
  const tAxis = { ...axisStyle, label: "t (s)", labelSize: 18, size: 36 };
  const seriesOf = () => [{ label: "t (s)" }, ...h.ids.map((id, i) => ({ label: id, stroke: vehicleColor(i), width: 1.4, points: { show: false } }))];
  const clickSeek = (u) => { u.over.addEventListener("click", () => { const t = u.posToVal(u.cursor.left, "x"); if (Number.isFinite(t)) seek(t); }); };
  const bp = () => runParams();
  state.plots.battery = new uPlot({
    width: width("#chart-battery"), height: 220, legend: { show: h.n <= 12 }, scales: { x: { time: false } },
    axes: [tAxis, { ...axisStyle, size: 52 }], series: seriesOf(),
    plugins: [guides(() => [{ y: bp().eMin + bp().reserve, color: "#ffb300", label: "E_min + reserve" }, { y: bp().eMin, color: "#e74c3c", label: "E_min" }])],
    hooks: { ready: [clickSeek] },
  }, [h.t, ...h.E], $("#chart-battery"));
  state.plots.margin = new uPlot({
    width: width("#chart-margin"), height: 220, legend: { show: false }, scales: { x: { time: false } },
    axes: [tAxis, { ...axisStyle, size: 52 }], series: seriesOf(),
    plugins: [guides(() => [{ y: H_EN_WARN_MV, color: "#ffb300", label: `warning ${H_EN_WARN_MV} mV` }, { y: 0, color: "#e74c3c", label: "reserve (h_en = 0)" }])],
    hooks: { ready: [clickSeek] },
  }, [h.t, ...h.h_en], $("#chart-margin"));
  state.plots.cost = new uPlot({
    width: width("#chart-cost"), height: 220, legend: { show: false }, scales: { x: { time: false } },
    axes: [tAxis, { ...axisStyle, size: 52, values: (u, vals) => vals.map((v) => (v === null ? "" : `${+v.toPrecision(4)} %`)) }],
    series: [{ label: "t (s)" }, { label: "H (%)", stroke: "#26c6da", width: 2, fill: "rgba(38,198,218,.10)", points: { show: false } }],
    plugins: [guides(() => [])],
    hooks: { ready: [clickSeek] },
  }, [h.t, hPct(h)], $("#chart-cost"));
}

function renderPlots() {
  const h = state.hist;
  if (!h || h.t.length < 1 || typeof uPlot === "undefined") return;
  if (!state.plots.battery) { makePlots(); return; }
  state.plots.battery.setData([h.t, ...h.E]);
  state.plots.margin.setData([h.t, ...h.h_en]);
  state.plots.cost.setData([h.t, hPct(h)]);
}

function redrawCursor() {
  for (const p of Object.values(state.plots)) if (p) p.redraw(false, false);
}

const resizer = new ResizeObserver(() => {
  const pairs = [["battery", "#chart-battery"], ["margin", "#chart-margin"], ["cost", "#chart-cost"]];
  for (const [k, sel] of pairs) {
    const p = state.plots[k];
    const w = $(sel).clientWidth;
    if (p && w && Math.abs(p.width - w) > 2) p.setSize({ width: w, height: 220 });
  }
});

// --- review: any run from its log (time slider, play x1..x100, frames at t) -------------------------------
function setReviewMode(mode) {
  state.rv.mode = mode;
  const pill = $("#rv-mode");
  pill.textContent = mode === "live" ? "live" : "review";
  pill.className = `pill ${mode === "live" ? "pill-ok" : "pill-warn"}`;
  if (mode === "live") { stopPlay(); if (state.last) { state.shown = withTrails(state.last); scheduleRender(); } }
  redrawCursor();
}

async function loadReview(id, { startAt = "end" } = {}) {
  try {
    const s = await api(`/api/runs/${id}/series?max_points=${SERIES_POINTS}`);
    if (state.selected !== id) return;
    state.rv.loaded = true;
    state.rv.tEnd = s.t_end_s;
    state.H0 = s.H0;
    // H is sampled with the coverage; put it on the fleet times (last value at or before each t).
    const H = [];
    let k = 0;
    for (const t of s.t) { while (k + 1 < s.H_t.length && s.H_t[k + 1] <= t) k += 1; H.push(s.H_t.length && s.H_t[k] <= t ? s.H[k] : null); }
    state.hist = { n: s.ids.length, ids: s.ids, t: s.t, E: s.E, h_en: s.h_en, H, stride: 1, count: s.t.length };
    destroyPlots();
    renderPlots();
    for (const e of s.events) addEvent({ t_s: e.t_s, kind: e.level === "warning" ? "alert" : "log", vehicle: e.vehicle, message: e.message });
    renderedEvents = -1;
    renderEvents();
    state.edits = s.edits;
    renderEditList();
    const slider = $("#rv-slider");
    slider.max = String(Math.max(s.t_end_s, 0.1));
    slider.step = String(Math.max(s.t_end_s / 2000, 0.01));
    setReviewMode("review");
    seek(startAt === "keep" && state.shown ? state.shown.t_s : s.t_end_s);
  } catch (err) {
    if (err instanceof ApiError && err.status === 409) return; // no log yet
    toast("Could not load the run's log", errorText(err), "err");
  }
}

function seek(t) {
  if (!state.selected) return;
  if (state.rv.mode !== "review") setReviewMode("review");
  const tEnd = state.rv.tEnd || Number($("#rv-slider").max) || 0;
  state.rv.t = Math.max(0, Math.min(t, tEnd));
  $("#rv-slider").value = String(state.rv.t);
  $("#rv-time").textContent = `${fmt(state.rv.t, 1)} / ${fmt(tEnd, 1)} s`;
  redrawCursor();
  if (state.rv.inflight) { state.rv.queued = state.rv.t; return; }
  fetchFrame(state.selected, state.rv.t);
}

async function fetchFrame(id, t) {
  state.rv.inflight = true;
  performance.mark("rsv-seek-start");
  try {
    const f = await api(`/api/runs/${id}/frame?t=${t.toFixed(3)}&trail_s=${TRAIL_S}`);
    if (state.selected !== id || state.rv.mode !== "review") return;
    state.shown = f;
    state.rv.tEnd = Math.max(state.rv.tEnd, f.t_end_s);
    renderFrame();
    performance.mark("rsv-seek-end");
    performance.measure("rsv-seek", "rsv-seek-start", "rsv-seek-end");
  } catch (err) {
    if (!(err instanceof ApiError && err.status === 409)) toast("Seek failed", errorText(err), "err");
  } finally {
    state.rv.inflight = false;
    if (state.rv.queued !== null && state.selected === id) {
      const next = state.rv.queued;
      state.rv.queued = null;
      fetchFrame(id, next);
    }
  }
}

function togglePlay() {
  if (state.rv.playing) { stopPlay(); return; }
  if (state.rv.mode !== "review") setReviewMode("review");
  if (state.rv.t >= state.rv.tEnd - 1e-6) state.rv.t = 0;
  state.rv.playing = true;
  $("#rv-play").textContent = "⏸";
  $("#rv-play").setAttribute("aria-label", "Pause playback");
  state.rv.lastTick = performance.now();
  const tick = (now) => {
    if (!state.rv.playing) return;
    const dt = (now - state.rv.lastTick) / 1000;
    state.rv.lastTick = now;
    const t = state.rv.t + dt * state.rv.speed;
    if (t >= state.rv.tEnd) { seek(state.rv.tEnd); stopPlay(); return; }
    seek(t);
    state.rv.raf = requestAnimationFrame(tick);
  };
  state.rv.raf = requestAnimationFrame(tick);
}

function stopPlay() {
  state.rv.playing = false;
  cancelAnimationFrame(state.rv.raf);
  $("#rv-play").textContent = "▶";
  $("#rv-play").setAttribute("aria-label", "Play");
}

// --- events and edits ----------------------------------------------------------------------------------
function addEvent(e) {
  // The same event may come from the registry (kind, from, to) and from the log (its text): one entry.
  const key = `${Number(e.t_s).toFixed(3)}|${e.vehicle ?? ""}`;
  if (!state.events.has(key) || e.kind !== "log") state.events.set(key, e);
}

let renderedEvents = -1;
function eventText(e) {
  let text = e.message || "";
  if (!text && e.kind === "mode") text = `${e.vehicle}: ${MODE_LABEL[e.from] || e.from} → ${MODE_LABEL[e.to] || e.to}`;
  if (!text) text = `${e.kind}${e.vehicle ? ` (${e.vehicle})` : ""}`;
  const extra = e.energy_mv !== null && e.energy_mv !== undefined ? ` · ${e.energy_mv.toFixed(0)} mV` : "";
  return text + extra;
}

function renderEvents() {
  if (state.events.size === renderedEvents) return;
  renderedEvents = state.events.size;
  const list = [...state.events.values()].sort((a, b) => b.t_s - a.t_s).slice(0, 500);
  $("#events-count").textContent = `${state.last && state.last.n_events ? state.last.n_events : list.length} total · click to jump there`;
  $("#events").replaceChildren(
    ...list.map((e) => el("li", { class: `ev-${e.kind}` },
      el("button", { type: "button", class: "ev-jump", "data-t": String(e.t_s), onclick: () => seek(e.t_s) },
        el("span", { class: "t", text: `${fmt(e.t_s, 1)} s` }), el("span", { text: eventText(e) })))),
  );
  if (!list.length) $("#events").append(el("li", { class: "muted", text: "No events yet." }));
}

function mergeEdits(recent) {
  const seen = new Set(state.edits.map((r) => `${r.step}|${JSON.stringify(r.edit)}`));
  for (const r of recent) if (!seen.has(`${r.step}|${JSON.stringify(r.edit)}`)) state.edits.push(r);
  state.edits.sort((a, b) => a.t_s - b.t_s);
}

let renderedEdits = "";
function renderEditList() {
  const key = `${state.selected}|${state.edits.length}`;
  if (key === renderedEdits) return;
  renderedEdits = key;
  $("#edits").replaceChildren(
    ...state.edits.slice().reverse().map((r) =>
      el("li", {}, el("button", { type: "button", class: "ev-jump", "data-t": String(r.t_s), onclick: () => seek(r.t_s) },
        el("span", { class: "t mono muted", text: `t = ${fmt(r.t_s, 2)} s  ` }), el("code", { text: compactJson(r.edit) })))),
  );
  if (!state.edits.length) $("#edits").append(el("li", { class: "muted", text: "No edits applied yet." }));
}

// --- live parameters -------------------------------------------------------------------------------------
function fillGains() {
  // The run's own scenario (defaults filled by the server), never a preset's: an uploaded scenario without
  // `gains` still lists every gain with its value.
  const s = state.runScenario.get(state.selected);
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

async function saveAsPlan() {
  const id = state.selected;
  if (!id) return;
  try {
    const sc = await api(`/api/runs/${id}/scenario`);
    await openPlanPage({ scenario: sc, name: $("#run-name").textContent });
    toast("Scenario opened in the plan editor", "edits applied; press Save plan to keep it", "ok");
  } catch (err) { toast("Could not read the run's scenario", errorText(err), "err"); }
}

async function runAgain() {
  const id = state.selected;
  if (!id) return;
  const run = state.runs.find((r) => r.id === id) || state.selectedRun;
  try {
    const sc = await api(`/api/runs/${id}/scenario`);
    const again = await api("/api/runs", { method: "POST", body: { scenario: sc, mode: run ? run.mode : "live", speed: run ? run.speed : 1, name: run ? run.name : undefined, source: `run:${id}` } });
    toast("Run started again", `${again.name} · ${shortId(again.id)}`, "ok");
    await refreshRuns();
    selectRun(again.id);
  } catch (err) { toast("Run again refused", errorText(err), "err"); }
}

async function rename(ev) {
  ev.preventDefault();
  const id = state.selected;
  const name = $("#rename-input").value.trim();
  try {
    const run = await api(`/api/runs/${id}`, { method: "PATCH", body: { name } });
    $("#rename-form").hidden = true;
    $("#run-name").hidden = false;
    renderRunHead(run);
    refreshRuns();
  } catch (err) { toast("Rename refused", errorText(err), "err"); }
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
  for (const b of document.querySelectorAll("#new-run .seg")) b.addEventListener("click", () => setSource(b.dataset.source));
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
  $("#btn-save-plan").addEventListener("click", saveAsPlan);
  $("#btn-run-again").addEventListener("click", runAgain);
  $("#btn-rename").addEventListener("click", () => {
    $("#rename-input").value = $("#run-name").textContent;
    $("#rename-form").hidden = false;
    $("#rename-input").focus();
  });
  $("#rename-form").addEventListener("submit", rename);
  $("#tab-2d").addEventListener("click", () => setView("2d"));
  $("#tab-3d").addEventListener("click", () => setView("3d"));
  $("#rv-play").addEventListener("click", togglePlay);
  $("#rv-speed").addEventListener("change", (e) => { state.rv.speed = Number(e.target.value); });
  $("#rv-slider").addEventListener("input", (e) => { stopPlay(); seek(Number(e.target.value)); });
  $("#rv-live").addEventListener("click", () => setReviewMode("live"));
  $("#runs-status").addEventListener("change", refreshRuns);
  let searchTimer = 0;
  $("#runs-search").addEventListener("input", () => { clearTimeout(searchTimer); searchTimer = setTimeout(refreshRuns, 250); });
  $("#nav-plan").addEventListener("click", (e) => { e.preventDefault(); openPlanPage(); });
  $("#nav-runs").addEventListener("click", (e) => { e.preventDefault(); showPage("runs"); history.replaceState(null, "", `${location.search}${state.selected ? `#run=${state.selected}` : "#"}`); });
  $("#apikey-save").addEventListener("click", () => {
    state.key = $("#apikey").value.trim();
    localStorage.setItem("rsv.apiKey", state.key);
    keyToastAt = 0;
    $("#apikey-box").classList.toggle("needs", !state.key);
    toast("API key set", "Used for every request and the stream.", "ok");
    init(true);
  });
  $("#apikey").addEventListener("keydown", (e) => { if (e.key === "Enter") $("#apikey-save").click(); });
  for (const sel of ["#chart-battery", "#chart-margin", "#chart-cost"]) resizer.observe($(sel));
}

async function init(again = false) {
  await loadConfig();
  try {
    await loadPresets();
  } catch (err) {
    if (err.status !== 401) toast("Could not load presets", errorText(err), "err");
  }
  await Promise.all([refreshRuns(), refreshPlans()]);
  if (again && state.selected) { const id = state.selected; state.selected = null; selectRun(id); } else await route();
}

/** Show what the address's hash names: #plan, #plan=<id>, #run=<id>. */
async function route() {
  const run = location.hash.match(/run=([0-9a-f]+)/);
  const plan = location.hash.match(/plan=([0-9a-f]+)/);
  if (plan) { if (planState.id !== plan[1]) await openPlanPage({ id: plan[1] }); else showPage("plan"); } else if (location.hash.startsWith("#plan")) await openPlanPage();
  else if (run) { showPage("runs"); selectRun(run[1]); }
}

window.addEventListener("hashchange", () => { route(); });

bind();
init();
setInterval(refreshRuns, RUNS_POLL_MS);
setTimeout(pollHealth, HEALTH_POLL_MS);
window.rsvDashboard = state; // for debugging and the browser tests
window.rsvPlan = planState;
