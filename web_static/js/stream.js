// The connection: the API and stream pills, the banner, the API-key prompt, and the run's WebSocket stream
// (frames into the history of the charts, trails, events and edits).

import { $, el, toast } from "./common.js";
import { state, MAX_POINTS, TRAIL_S } from "./state.js";
import { destroyPlots } from "./charts.js";
import { scheduleRender } from "./fleet.js";
import { addEvent, mergeEdits } from "./review.js";
import { refreshRuns } from "./runs.js";
export function setBanner(text, bad = false) {
  const b = $("#banner");
  if (!text) { b.hidden = true; b.textContent = ""; return; }
  b.replaceChildren(el("span", { class: "spinner", "aria-hidden": "true" }), el("span", { text }));
  b.classList.toggle("bad", bad);
  b.hidden = false;
}

export function markServer(up) {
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

export function refreshBanner() {
  if (state.serverUp === false) {
    setBanner("Server unreachable: disconnected, reconnecting…", true);
  } else if (state.selected && !state.wsEnded && state.ws === null && state.wsTimer !== null) {
    setBanner(`Live stream disconnected, reconnecting in ${Math.round(state.wsRetryMs / 1000)} s…`);
  } else {
    setBanner("");
  }
}

export let keyToastAt = 0;
export function needKey(missing) {
  const box = $("#apikey-box");
  box.hidden = false;
  box.classList.toggle("needs", missing);
  if (missing && performance.now() - keyToastAt > 30000) { // not on every poll
    keyToastAt = performance.now();
    toast("API key needed", state.key ? "The API key was refused: check it at the top right." : "This server needs an API key: enter it at the top right.", "err");
  }
}

/** Let the next refused key show its toast at once (a new key was entered). */
export function resetKeyToast() { keyToastAt = 0; }

export function closeStream() {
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

export function openStream(id) {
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
      setStreamPill(`ended (${data.status})`, data.status === "finished" ? "pill-ok" : data.status === "failed" ? "pill-bad" : "pill-wait");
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
  const batch = state.selectedRun && state.selectedRun.mode === "batch";
  if (f.status === "paused") setStreamPill("paused", "pill-warn");
  else if (f.status === "running") setStreamPill(batch ? "batch, 1 Hz" : "live", "pill-ok");
  record(f);
  reachedSpeed(f);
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

export function withTrails(f) {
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

/** The speed the run really reaches (simulated s per wall s over the last ~5 s of frames), shown when it is
 * clearly below the pacing asked for (a machine too slow for 10x shows the 5-7x it reaches). */
const paceSamples = [];
let paceRun = null;
function reachedSpeed(f) {
  const now = performance.now() / 1000;
  if (paceRun !== state.selected || (paceSamples.length && f.t_s < paceSamples[paceSamples.length - 1][1])) paceSamples.length = 0;
  paceRun = state.selected;
  paceSamples.push([now, f.t_s]);
  while (paceSamples.length > 2 && now - paceSamples[0][0] > 5) paceSamples.shift();
  const box = $("#speed-reached");
  const run = state.runs.find((r) => r.id === state.selected) || state.selectedRun;
  const asked = run ? run.speed : 0;
  const [w0, t0] = paceSamples[0];
  const live = f.status === "running" && run && run.mode === "live";
  if (!live || !asked || now - w0 < 3) { box.hidden = true; return; }
  const reached = (f.t_s - t0) / (now - w0);
  box.hidden = reached >= 0.9 * asked;
  box.textContent = `reaching ${reached.toFixed(1)}× of the ${asked}× asked (the machine is the limit)`;
}
