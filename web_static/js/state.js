// The dashboard's shared state (one object, read and written by every role module) and its constants.

// How modes, battery margins and vehicles are shown: GET /api/config's `display`, the one definition (the
// server's rsv_engine.control.modes and server/display.py), loaded once at start (app.js calls setDisplay).
// Until then (or without a server) nothing is a warning and modes show their names.
export const display = {
  modes: [], mode_labels: {}, mode_colors: {}, margin_warn_mv: -Infinity, margin_danger_mv: -Infinity,
  margin_colors: {}, vehicle_palette: [],
};
export const modeLabel = (m) => display.mode_labels[m] || m;
/** The margin level of an energy margin h_en (mV): "danger" below the reserve, "warn" while thin, else "". */
export const marginLevel = (h) => (h < display.margin_danger_mv ? "danger" : h < display.margin_warn_mv ? "warn" : "");

/** Take the served display definitions: the mode badges' and battery meters' colours become CSS variables. */
export function setDisplay(served) {
  Object.assign(display, served);
  const root = document.documentElement.style;
  for (const [level, color] of Object.entries(display.margin_colors)) root.setProperty(`--margin-${level}`, color);
  let tag = document.getElementById("display-modes");
  if (!tag) {
    tag = document.createElement("style");
    tag.id = "display-modes";
    document.head.append(tag);
  }
  tag.textContent = display.modes.map((m) => `.mode-${m} { --mode: ${display.mode_colors[m]}; }`).join("\n");
}
export const ACTIVE = new Set(["queued", "running", "paused"]);
export const MAX_POINTS = 4000; // chart samples kept per live run (older ones are thinned)
export const SERIES_POINTS = 1500; // samples asked for when reviewing a run
export const TRAIL_S = 30;
export const RUNS_POLL_MS = 2000;
export const HEALTH_POLL_MS = 3000;
export const H_UNIT = "m⁴ × density units (∫ |q − p_i|² φ(q) dq)";
// `?viewer=off` leaves the 3D view out (software-rendered WebGL is costly on small machines).
export const VIEWER_OFF = new URLSearchParams(location.search).get("viewer") === "off";

export const state = {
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
  waits: null, // per boat {queued_s, blocked_s, yielding_s} from a finished run's summary
  view: "2d",
  rv: { mode: "live", t: 0, tEnd: 0, playing: false, speed: 10, inflight: false, queued: null, raf: 0, lastTick: 0, loaded: false },
  map: null,
  fleet: null,
};


// --- formatting --------------------------------------------------------------------------------------
export const compactJson = (obj) => JSON.stringify(obj, (k, v) => (typeof v === "number" && !Number.isInteger(v) ? +v.toPrecision(4) : v));
export function fmtRaw(h) {
  if (h === null || h === undefined || !Number.isFinite(h)) return "—";
  return Math.abs(h) >= 1e5 ? h.toExponential(4) : h.toFixed(1);
}
export function fmtWhen(iso) {
  const d = new Date(iso);
  const today = new Date().toDateString() === d.toDateString();
  const time = d.toLocaleTimeString([], { hour: "2-digit", minute: "2-digit" });
  return today ? time : `${d.toLocaleDateString([], { day: "numeric", month: "short" })} ${time}`;
}

/** The selected run's battery levels drawn on the charts (its scenario's, else the BatterySpec defaults). */
export function runParams() {
  const s = state.runScenario.get(state.selected);
  const b = (s && s.battery) || {};
  return { reserve: b.reserve_mv ?? 524, eMin: b.e_min_mv ?? 3000 };
}
