// What a frame shows outside the charts: the stats row, the fleet's battery cards with their estimates,
// the energy alerts and the 2D map's fleet layer (live or under review).

import { $, el, fmt, fmtDur } from "./common.js";
import { vehicleColor } from "./map2d.js";
import { state, display, marginLevel, modeLabel, H_UNIT, fmtRaw } from "./state.js";
import { renderPlots } from "./charts.js";
import { renderEditList, renderEvents } from "./review.js";
import { mapEditable, mapEditor } from "./mapedit.js";
export function showH(H) {
  const box = $("#stat-h");
  if (H === null || H === undefined || !Number.isFinite(H)) { box.textContent = "—"; box.title = ""; return; }
  if (state.H0 === null || !Number.isFinite(state.H0)) state.H0 = H;
  box.textContent = state.H0 > 0 ? `${((100 * H) / state.H0).toFixed(1)} %` : fmtRaw(H);
  box.title = `H = ${fmtRaw(H)} ${H_UNIT}; initial H = ${fmtRaw(state.H0)}`;
}

export function scheduleRender() {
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

export function renderFrame() {
  const f = state.shown;
  if (!f) return;
  $("#stat-t").textContent = `${fmt(f.t_s, 1)} s`;
  if (Number.isFinite(f.H0) && f.H0 > 0) state.H0 = f.H0; // the run's own first H (live frames carry it)
  showH(f.H);
  if (state.runDuration) $("#run-progress").style.width = `${Math.min(100, (100 * f.t_s) / state.runDuration)}%`;
  const counts = {};
  for (const v of f.vehicles) counts[v.mode] = (counts[v.mode] || 0) + 1;
  $("#stat-modes").textContent = Object.entries(counts).map(([m, c]) => `${c} ${modeLabel(m)}`).join(" · ") || "—";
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
  if (state.fleet && state.view === "2d") {
    state.fleet.setEditor(mapEditable(f) ? mapEditor : null);
    state.fleet.update(f, state.runScenario.get(state.selected));
  }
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

export function renderInvariants(f) {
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
            el("dt", { text: "to dock" }), el("dd", { class: "tts" }),
            el("dt", { text: "waited" }), el("dd", { class: "wait" })))),
    );
    $("#fleet-summary").textContent = `${n} vehicles`;
  }
  const bat = f.battery || { e_min_mv: 3000, e_max_mv: 4200 };
  const span = Math.max(bat.e_max_mv - bat.e_min_mv, 1e-9);
  let lowest = -1;
  const danger = [], warn = [];
  f.vehicles.forEach((v, i) => { if (lowest < 0 || v.E < f.vehicles[lowest].E) lowest = i; });
  const cards = new Map([...box.children].map((c) => [c.dataset.vehicle, c]));
  f.vehicles.forEach((v, i) => {
    const card = cards.get(v.id);
    if (!card) return;
    const pct = Math.max(0, Math.min(100, (100 * (v.E - bat.e_min_mv)) / span));
    card.classList.toggle("lowest", i === lowest);
    const level = marginLevel(v.h_en);
    const isDanger = level === "danger", isWarn = level === "warn" && v.mode !== "CHARGE";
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
    badge.textContent = modeLabel(v.mode);
    badge.className = `mode mode-${v.mode}`;
    card.querySelector(".e").textContent = `${v.E.toFixed(0)} mV`;
    card.querySelector(".hen").textContent = `${v.h_en.toFixed(1)} mV`;
    // The server's estimates (battery model, the boat's mode and speed: server/runs/estimates.py).
    const eta = v.eta || {};
    let tfr;
    if (v.mode === "CHARGE") tfr = eta.full_s !== null && eta.full_s !== undefined ? `charging, full in ${fmtDur(eta.full_s)}` : "charging";
    else if (v.mode === "RETURN") tfr = "returning now";
    else if (eta.forced_return_s === null || eta.forced_return_s === undefined) tfr = "—";
    else tfr = eta.forced_return_s <= 0 ? "now" : `≈ ${fmtDur(eta.forced_return_s)}`;
    card.querySelector(".tte").textContent = tfr;
    let tts;
    if (v.mode === "CHARGE") tts = "docked";
    else if (eta.dock_s === null || eta.dock_s === undefined) tts = v.mode === "RETURN" ? "waiting for the dock" : "—";
    else tts = `≈ ${fmtDur(eta.dock_s)}`;
    card.querySelector(".tts").textContent = tts;
    card.querySelector(".wait").textContent = waitText(v.wait ?? (state.waits && state.waits[v.id]));
    card.classList.toggle("blocked", Boolean(v.wait && (v.wait.narrow || v.wait.yielding)));
  });
  // Most urgent first (lowest margin h_en; charging boats last), so the boat to watch is always in view.
  const urgency = (v) => (v.mode === "CHARGE" ? 1e9 + v.h_en : v.h_en);
  const order = f.vehicles.slice().sort((a, b) => urgency(a) - urgency(b)).map((v) => v.id);
  const now = [...box.children].map((c) => c.dataset.vehicle);
  if (order.join("|") !== now.join("|")) for (const id of order) { const c = cards.get(id); if (c) box.append(c); }
  renderAlerts(danger, warn);
}

/** Time queued at the dock, blocked outside a one-way narrow and yielding one; what the boat waits for now. */
export function waitText(w) {
  if (!w) return "—";
  const parts = [];
  if (w.queued_s > 0) parts.push(`queued ${fmtDur(w.queued_s)}`);
  if (w.blocked_s > 0) parts.push(`blocked ${fmtDur(w.blocked_s)}`);
  if (w.yielding_s > 0) parts.push(`yielded ${fmtDur(w.yielding_s)}`);
  const now = w.yielding ? ` · yielding ${w.narrow || "a narrow"} now` : w.narrow ? ` · waiting for ${w.narrow} now` : "";
  return (parts.join(" · ") || "never") + now;
}

function renderAlerts(danger, warn) {
  const box = $("#alert-banner");
  if (!danger.length && !warn.length) { box.hidden = true; box.textContent = ""; return; }
  const parts = [];
  if (danger.length) parts.push(`${danger.map((v) => v.id).join(", ")} below the energy reserve (h_en ${danger.map((v) => v.h_en.toFixed(1)).join(", ")} mV)`);
  if (warn.length) parts.push(`${warn.map((v) => v.id).join(", ")} low energy margin (h_en < ${display.margin_warn_mv} mV)`);
  box.className = `alert-banner ${danger.length ? "danger" : "warn"}`;
  box.replaceChildren(el("b", { text: danger.length ? "Energy alert: " : "Energy warning: " }), el("span", { text: parts.join(" · ") }));
  box.hidden = false;
}
