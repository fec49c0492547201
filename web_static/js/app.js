// RSV Coverage dashboard: runs (live from the WebSocket stream, any run reviewed from its log), saved plans
// and the plan editor (plan.js), alerts, edits via PATCH. Plain ES modules, no build step; charts by uPlot,
// maps by Leaflet (both vendored). This module starts the page; the roles live in their own modules:
// state.js (shared state, constants), runs.js (pages, lists, the selected run), stream.js (connection and
// frames), fleet.js (cards, stats, map layer), charts.js, review.js (log review, events, edits), params.js.

import { $, hooks, api, errorText, toast } from "./common.js";
import { basemapDefaults, vehicleColor } from "./map2d.js";
import { openPlanPage, loadPresets, presetScenario, refreshPlans, refreshRuns, rename, runAction, runAgain, saveAsPlan,
  selectRun, setSource, setView, showPage, showPresetDesc, submitNewRun, downloadLog } from "./runs.js";
import { planState } from "./plan.js";
import { state, setDisplay, HEALTH_POLL_MS, RUNS_POLL_MS } from "./state.js";
import { resizer } from "./charts.js";
import { showGainValue, submitGain, submitSpeed } from "./params.js";
import { seek, setReviewMode, stopPlay, togglePlay } from "./review.js";
import { markServer, needKey, openStream, resetKeyToast } from "./stream.js";

export { vehicleColor };

hooks.key = () => state.key;
hooks.onServer = (up) => markServer(up);
hooks.onUnauthorized = () => needKey(true);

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
  if (state.config.display) setDisplay(state.config.display);
  basemapDefaults.url = state.config.basemap_url || null;
  basemapDefaults.attribution = state.config.basemap_attribution || "";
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
    resetKeyToast();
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
