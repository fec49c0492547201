// Review: any run from its log (time slider, play x1..x100, the frame at t from the server), and the
// run's timeline lists (events and applied edits; a click seeks there).

import { $, el, api, ApiError, errorText, toast, fmt } from "./common.js";
import { state, modeLabel, SERIES_POINTS, TRAIL_S, compactJson } from "./state.js";
import { destroyPlots, redrawCursor, renderPlots } from "./charts.js";
import { renderFrame, scheduleRender } from "./fleet.js";
import { withTrails } from "./stream.js";
export function setReviewMode(mode) {
  state.rv.mode = mode;
  const pill = $("#rv-mode");
  pill.textContent = mode === "live" ? "live" : "review";
  pill.className = `pill ${mode === "live" ? "pill-ok" : "pill-warn"}`;
  if (mode === "live") { stopPlay(); if (state.last) { state.shown = withTrails(state.last); scheduleRender(); } }
  redrawCursor();
}

export async function loadReview(id, { startAt = "end" } = {}) {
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

export function seek(t) {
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

export function togglePlay() {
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

export function stopPlay() {
  state.rv.playing = false;
  cancelAnimationFrame(state.rv.raf);
  $("#rv-play").textContent = "▶";
  $("#rv-play").setAttribute("aria-label", "Play");
}

// --- events and edits ----------------------------------------------------------------------------------
export function addEvent(e) {
  // The same event may come from the registry (kind, from, to) and from the log (its text): one entry.
  const key = `${Number(e.t_s).toFixed(3)}|${e.vehicle ?? ""}`;
  if (!state.events.has(key) || e.kind !== "log") state.events.set(key, e);
}

let renderedEvents = -1;
/** Render the event list again even if its size did not change (a log's events replaced the stream's). */
export function invalidateEvents() { renderedEvents = -1; }
function eventText(e) {
  let text = e.message || "";
  if (!text && e.kind === "mode") text = `${e.vehicle}: ${modeLabel(e.from)} → ${modeLabel(e.to)}`;
  if (!text) text = `${e.kind}${e.vehicle ? ` (${e.vehicle})` : ""}`;
  const extra = e.energy_mv !== null && e.energy_mv !== undefined ? ` · ${e.energy_mv.toFixed(0)} mV` : "";
  return text + extra;
}

export function renderEvents() {
  if (state.events.size + state.edits.length === renderedEvents) return;
  renderedEvents = state.events.size + state.edits.length;
  const edits = editChanges().map(({ r, lines }) => ({ t_s: r.t_s, kind: "edit", message: `edit: ${lines.map((c) => `${c.path} ${c.old} → ${c.now}`).join(", ")}` }));
  const list = [...state.events.values(), ...edits].sort((a, b) => b.t_s - a.t_s).slice(0, 500);
  $("#events-count").textContent = `${state.last && state.last.n_events ? state.last.n_events : list.length} total · click to jump there`;
  $("#events").replaceChildren(
    ...list.map((e) => el("li", { class: `ev-${e.kind}` },
      el("button", { type: "button", class: "ev-jump", "data-t": String(e.t_s), onclick: () => seek(e.t_s) },
        el("span", { class: "t", text: `${fmt(e.t_s, 1)} s` }), el("span", { text: eventText(e) })))),
  );
  if (!list.length) $("#events").append(el("li", { class: "muted", text: "No events yet." }));
}

export function mergeEdits(recent) {
  const seen = new Set(state.edits.map((r) => `${r.step}|${JSON.stringify(r.edit)}`));
  for (const r of recent) if (!seen.has(`${r.step}|${JSON.stringify(r.edit)}`)) state.edits.push(r);
  state.edits.sort((a, b) => a.t_s - b.t_s);
}

let renderedEdits = "";
/** Each applied edit as "path old → new" lines, walked from the scenario as submitted (the run's detail). */
export function editChanges() {
  const base = state.selectedRun && state.selectedRun.scenario ? structuredClone(state.selectedRun.scenario) : null;
  const short = (v) => (v === undefined ? "?" : typeof v === "object" && v !== null ? compactJson(v) : String(typeof v === "number" ? +v.toPrecision(6) : v));
  return state.edits.map((r) => {
    const lines = [];
    const walk = (edit, cur, path) => {
      for (const [k, v] of Object.entries(edit || {})) {
        const here = path ? `${path}.${k}` : k;
        if (v !== null && typeof v === "object" && !Array.isArray(v) && cur && typeof cur[k] === "object" && !Array.isArray(cur[k])) {
          walk(v, cur[k], here);
        } else {
          const old = cur ? cur[k] : undefined;
          lines.push({ path: here, old: short(old), now: short(v) });
          if (cur) cur[k] = structuredClone(v);
        }
      }
    };
    walk(r.edit, base, "");
    return { r, lines };
  });
}

export function renderEditList() {
  const key = `${state.selected}|${state.edits.length}|${state.selectedRun ? 1 : 0}`;
  if (key === renderedEdits) return;
  renderedEdits = key;
  $("#edits").replaceChildren(
    ...editChanges().reverse().map(({ r, lines }) =>
      el("li", {}, el("button", { type: "button", class: "ev-jump", "data-t": String(r.t_s), onclick: () => seek(r.t_s) },
        el("span", { class: "t mono muted", text: `t = ${fmt(r.t_s, 2)} s  ` }),
        ...lines.map((c) => el("code", { class: "edit-change", text: `${c.path} ${c.old} → ${c.now}` }))))),
  );
  if (!state.edits.length) $("#edits").append(el("li", { class: "muted", text: "No edits applied yet." }));
  renderedEvents = -1; // the event list shows the edits too
}
