// Live edits from the run's 2D map: density hotspots added, moved, reshaped and removed, docks moved, all
// through PATCH /api/runs/{id}/params (the validated path the 3D view and the gain form use). A refused edit
// (422, e.g. a dock on land) is shown on the map with the field it names, and the marker goes back.

import { api, el, errorText, fieldOf, toast } from "./common.js";
import { regionRings } from "./map2d.js";
import { ACTIVE, state } from "./state.js";

const DEFAULT_WEIGHT = 3.0;

function scenario() {
  return state.runScenario.get(state.selected) || null;
}

function components() {
  const f = state.shown; // the hotspots as the map shows them (their indices are the ones the operator sees)
  const d = (f && f.density) || (scenario() || {}).density;
  return (d && d.components) || [];
}

/** A new hotspot's spread: a tenth of the area's width (as the plan editor's). */
function defaultSigma() {
  const rings = regionRings((scenario() || {}).region);
  const xs = rings[0] ? rings[0].map((q) => q[0]) : [0, 100];
  return Math.max(1, Math.round((Math.max(...xs) - Math.min(...xs)) * 10) / 100);
}

async function submit(body, what) {
  const id = state.selected;
  const fleet = state.fleet;
  try {
    const res = await api(`/api/runs/${id}/params`, { method: "PATCH", body });
    if (res && res.scenario && id === state.selected) {
      state.runScenario.set(id, res.scenario);
      // Shown at once (the next frames carry it once applied).
      if (state.shown) state.shown = { ...state.shown, density: res.scenario.density, stations: res.scenario.stations };
      if (state.shown) fleet.update(state.shown, res.scenario);
    }
    fleet.showEditResult(true, el("span", {}, el("b", { text: "Accepted: " }), what, " (applied at the next step)"));
    return true;
  } catch (err) {
    const detail = Array.isArray(err.detail) ? err.detail : null;
    const node = el("span", {}, el("b", { text: `Refused (${err.status || "?"}): ` }));
    if (detail) for (const e of detail) node.append(el("code", { text: fieldOf(e) }), ` ${e.msg ?? ""} `);
    else node.append(errorText(err));
    fleet.showEditResult(false, node);
    toast("Edit refused", errorText(err), "err");
    fleet.resetEdits(); // the dragged marker goes back where the run has it
    return false;
  }
}

const round2 = (v) => (typeof v === "number" ? Math.round(v * 100) / 100 : v);

export const mapEditor = {
  addHotspot(p) {
    const s = defaultSigma();
    return submit({ add_gaussians: [{ mean: p.map(round2), sigma: [s, s], weight: DEFAULT_WEIGHT }] }, `hotspot added at ${p[0].toFixed(1)}, ${p[1].toFixed(1)} m`);
  },
  moveHotspot(k, p) {
    const g = components()[k];
    if (!g) return Promise.resolve(false);
    return submit({ remove_gaussians: [k], add_gaussians: [{ ...g, mean: p.map(round2) }] }, `hotspot #${k} moved to ${p[0].toFixed(1)}, ${p[1].toFixed(1)} m`);
  },
  setHotspot(k, g) {
    return submit({ remove_gaussians: [k], add_gaussians: [{ mean: g.mean, sigma: g.sigma.map(round2), weight: round2(g.weight) }] }, `hotspot #${k}: weight ${g.weight}, σ ${g.sigma[0]} × ${g.sigma[1]} m`);
  },
  removeHotspot(k) {
    return submit({ remove_gaussians: [k] }, `hotspot #${k} removed`);
  },
  moveDock(id, p, radius) {
    const edit = { id, position: p.map(round2) };
    if (radius !== undefined) edit.radius_m = round2(radius);
    const where = p.every((v) => typeof v === "number") ? `${p[0].toFixed(1)}, ${p[1].toFixed(1)} m` : String(p);
    return submit({ stations: [edit] }, `dock ${id} moved to ${where}`);
  },
};

/** Whether the map may edit the selected run now: a live run, still active, watched live (not reviewed). */
export function mapEditable(frame) {
  const run = state.runs.find((r) => r.id === state.selected) || state.selectedRun;
  const status = (frame && frame.status) || (run && run.status);
  return !!run && run.mode === "live" && ACTIVE.has(status) && state.rv.mode === "live";
}
