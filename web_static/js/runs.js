// Runs and plans: the pages, the new-run form, the saved plans and runs lists, selecting a run (its head,
// the 2D/3D tabs) and the run's actions (pause, resume, stop, log, save as plan, run again, rename).

import { $, el, api, errorNode, errorText, toast, fmt, shortId } from "./common.js";
import { createMap, createFleetLayer } from "./map2d.js";
import { initPlan, loadScenario, newFromPreset, openPlan, planState, planVisible } from "./plan.js";
import { state, ACTIVE, VIEWER_OFF, fmtWhen } from "./state.js";
import { destroyPlots } from "./charts.js";
import { renderInvariants } from "./fleet.js";
import { fillGains } from "./params.js";
import { addEvent, loadReview, renderEditList, renderEvents, stopPlay } from "./review.js";
import { closeStream, openStream } from "./stream.js";
export function showPage(page) {
  state.page = page;
  $("#plan-view").hidden = page !== "plan";
  $("#run-view").hidden = page !== "runs" || !state.selected;
  $("#no-run").hidden = page !== "runs" || !!state.selected;
  $("#nav-plan").toggleAttribute("aria-current", page === "plan");
  $("#nav-runs").toggleAttribute("aria-current", page === "runs");
  if (page === "plan") { $("#nav-plan").setAttribute("aria-current", "page"); planVisible(); } else $("#nav-runs").setAttribute("aria-current", "page");
  if (page === "plan") setView("2d"); // the 3D view stops rendering off the run page
}

export async function openPlanPage({ id = null, scenario = null, name = "" } = {}) {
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
export async function loadPresets() {
  const data = await api("/api/presets");
  state.presets = data.items || [];
  const sel = $("#preset");
  sel.replaceChildren(...state.presets.map((p) => el("option", { value: p.name, text: `${p.name} · ${p.n_vehicles} boats` })));
  const paper = state.presets.find((p) => p.name === "paper");
  if (paper) sel.value = "paper";
  $("#plan-new").replaceChildren(el("option", { value: "", text: "choose…" }), el("option", { value: "__blank__", text: "(blank: draw everything)" }), ...state.presets.map((p) => el("option", { value: p.name, text: p.name })));
  showPresetDesc();
}

export function showPresetDesc() {
  const p = state.presets.find((x) => x.name === $("#preset").value);
  $("#preset-desc").textContent = p ? `${p.description} (${p.n_stations} stations, ${p.duration_s} s)` : "";
}

export async function presetScenario(name) {
  if (!state.presetScenario.has(name)) state.presetScenario.set(name, await api(`/api/presets/${encodeURIComponent(name)}`));
  return state.presetScenario.get(name);
}

export function setSource(source) {
  state.source = source;
  for (const b of document.querySelectorAll("#new-run .seg")) {
    const on = b.dataset.source === source;
    b.classList.toggle("active", on);
    b.setAttribute("aria-selected", String(on));
  }
  $(".source-preset").hidden = source !== "preset";
  $(".source-scenario").hidden = source !== "scenario";
}

export async function submitNewRun(ev) {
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
export async function refreshPlans() {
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
export async function refreshRuns() {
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
export function selectRun(id) {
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
  state.waits = null;
  state.rv = { ...state.rv, mode: "live", t: 0, tEnd: 0, playing: false, inflight: false, queued: null, loaded: false };
  destroyPlots();
  if (state.fleet) state.fleet.clear();
  $("#vehicles").replaceChildren();
  $("#events").replaceChildren();
  $("#edits").replaceChildren();
  $("#gain-result").hidden = true;
  $("#map-edit .edit-result").hidden = true;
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
        // Time each boat waited over the run (review frames come from the log, which does not carry it).
        const per = (summary.traffic && summary.traffic.per_vehicle) || null;
        state.waits = per && Object.fromEntries(Object.entries(per).map(([vid, w]) => [vid, { ...w, narrow: null, yielding: false }]));
        renderInvariants(null);
      } catch { /* no summary (failed early) */ }
      if (d.has_log) loadReview(id, { startAt: "end" });
    }
  } catch (err) {
    toast("Could not load the run", errorText(err), "err");
  }
}

export function renderRunHead(run) {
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
    // Watching it live (or a batch run's 1 Hz frames, which may end seconds before the log does): its end;
    // scrubbing it: where the operator is.
    loadReview(run.id, { startAt: state.rv.mode === "live" ? "end" : "keep" });
  }
}

// --- 2D map / 3D view tabs -------------------------------------------------------------------------------
function ensureRunMap() {
  if (state.map) return;
  state.map = createMap($("#run-map"));
  state.fleet = createFleetLayer(state.map, { editBar: $("#map-edit") });
}

export function setView(view) {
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

// --- run actions ----------------------------------------------------------------------------------------------
export async function runAction(action) {
  const id = state.selected;
  if (!id) return;
  try {
    const run = await api(`/api/runs/${id}/${action}`, { method: "POST" });
    if (action === "pause" || action === "resume") { // on the charts and in the events, at the simulated time
      const t = state.last ? state.last.t_s : run.sim_time_s;
      addEvent({ t_s: t, kind: "control", action: action === "pause" ? "paused" : "resumed", message: `${action === "pause" ? "paused" : "resumed"} by the operator` });
      renderEvents();
    }
    renderRunHead(run);
    toast(`Run ${run.status}`, `${run.name} · ${shortId(run.id)}`, "ok");
    refreshRuns();
  } catch (err) {
    toast(`${action} refused`, errorText(err), "err");
  }
}

export async function downloadLog() {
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

export async function saveAsPlan() {
  const id = state.selected;
  if (!id) return;
  try {
    const sc = await api(`/api/runs/${id}/scenario`);
    await openPlanPage({ scenario: sc, name: $("#run-name").textContent });
    toast("Scenario opened in the plan editor", "edits applied; press Save plan to keep it", "ok");
  } catch (err) { toast("Could not read the run's scenario", errorText(err), "err"); }
}

export async function runAgain() {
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

export async function rename(ev) {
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
