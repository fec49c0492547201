// The plan page: a 2D editor (Leaflet + Leaflet-Geoman, vendored) for the water (area and islands), docks,
// boats, density hotspots, duration and every gain (a form generated from the scenario JSON schema);
// saved plans (/api/scenarios), JSON / GeoJSON download and upload, run live / batch.

/* global L */
import { $, el, api, ApiError, errorNode, errorText, fieldOf, toast, download, shortId } from "./common.js";
import { chartLonLat, createMap, ll, xy, regionRings, round2 } from "./map2d.js";

const CHECK_DEBOUNCE_MS = 350;
const HISTORY_MAX = 200; // undo steps kept (each a scenario as JSON: a few kB for a harbour plan)
export const BLANK = "__blank__"; // "New from preset": an empty map with the paper preset's parameters
const EDIT_OPTS = { allowSelfIntersection: false, removeVertexOn: "contextmenu", snappable: false, draggable: false };
const AREA_STYLE = { color: "#4aa3ff", weight: 2, fillColor: "#0b3a66", fillOpacity: 0.35 };
const ISLAND_STYLE = { color: "#c49a6c", weight: 2, fillColor: "#5b4630", fillOpacity: 0.85 };
// The form: scenario sections generated from the JSON schema (numbers only; nested objects by path).
const FORM_SECTIONS = [
  ["Mission", ["duration_s", "dt_s", "cvt_rate_hz", "coverage_tolerance_m", "clearance_m", "d_safe_m", "seed"]],
  ["Battery and reserve", ["battery"]],
  ["Guidance gains", ["gains.guidance"]],
  ["Energy barrier", ["gains.barrier"]],
  ["Tracking differentiator", ["gains.differentiator"]],
  ["Observer (ESO)", ["gains.observer"]],
  ["Kinetic control", ["gains.control"]],
];
const UNITS = [
  ["_mv_per_s", "mV/s"], ["_m_per_s", "m/s"], ["_rad_per_s", "rad/s"], ["_per_s", "1/s"], ["_mv", "mV"],
  ["_rad", "rad"], ["_m2", "m²"], ["_m", "m"], ["_s", "s"], ["_hz", "Hz"], ["_nm", "N·m"], ["_n", "N"],
  ["_kg_m2", "kg·m²"], ["_kg", "kg"],
];

const P = {
  ready: false, m: null, schema: null, id: null, name: "", sc: null, dirty: false, tool: null,
  area: null, islands: [], docks: [], boats: [], hotspots: [], marks: null, checkTimer: null, checkSeq: 0,
  onRun: null, onSaved: null, warnings: [],
  undo: [], redo: [], now: null, // the editor's history: scenarios as JSON, `now` the one shown
};

export const planState = P; // for the browser tests

// --- set-up -----------------------------------------------------------------------------------------
export async function initPlan({ onRun, onSaved }) {
  P.onRun = onRun;
  P.onSaved = onSaved;
  if (P.ready) return;
  P.ready = true;
  P.m = createMap($("#plan-map"), { basemapUrl: localStorage.getItem("rsv.basemap") || "" });
  const map = P.m.map;
  P.marks = L.layerGroup().addTo(map);
  // Geoman's vertex handles are keyboard-focusable markers (role=button) without a name: give them one.
  new MutationObserver(() => {
    for (const m of document.querySelectorAll("#plan-map .marker-icon:not([aria-label])")) {
      m.setAttribute("aria-label", m.classList.contains("marker-icon-middle") ? "insert a vertex here (drag)" : "vertex (drag to move, right-click to delete)");
    }
  }).observe($("#plan-map"), { childList: true, subtree: true });
  map.pm.setGlobalOptions({ allowSelfIntersection: false, snappable: false, templineStyle: { color: "#7fe3ee" }, hintlineStyle: { color: "#7fe3ee", dashArray: [4, 4] } });
  map.on("pm:create", onCreate);
  map.on("click", onMapClick);
  for (const b of document.querySelectorAll("#plan-tools [data-tool]")) b.addEventListener("click", () => setTool(b.dataset.tool));
  $("#plan-name").addEventListener("input", () => { P.dirty = true; });
  $("#plan-new").addEventListener("change", (e) => newFromPreset(e.target.value));
  $("#plan-save").addEventListener("click", () => savePlan(false));
  $("#plan-save-new").addEventListener("click", () => savePlan(true));
  $("#plan-delete").addEventListener("click", deletePlan);
  $("#plan-dl-json").addEventListener("click", () => download(`${fileName()}.json`, JSON.stringify(buildScenario(), null, 2)));
  $("#plan-dl-geojson").addEventListener("click", downloadGeojson);
  $("#plan-upload").addEventListener("change", upload);
  $("#plan-coast").addEventListener("change", importCoast);
  $("#plan-run-live").addEventListener("click", () => runPlan("live"));
  $("#plan-run-batch").addEventListener("click", () => runPlan("batch"));
  $("#plan-undo").addEventListener("click", undo);
  $("#plan-redo").addEventListener("click", redo);
  document.addEventListener("keydown", onKey);
  $("#plan-basemap").value = localStorage.getItem("rsv.basemap") || "";
  $("#plan-basemap").addEventListener("change", (e) => {
    const url = e.target.value.trim();
    localStorage.setItem("rsv.basemap", url);
    P.m.setBasemap(url);
  });
  try {
    P.schema = await api("/api/scenarios/schema");
  } catch (err) {
    toast("Could not load the scenario schema", errorText(err), "err");
  }
}

export function planVisible() {
  if (P.m) setTimeout(() => { P.m.map.invalidateSize(); if (P.sc) P.m.fitRings(regionRings(P.sc.region)); }, 0);
}

function fileName() {
  return ($("#plan-name").value.trim() || "plan").replace(/[^A-Za-z0-9_.-]+/g, "_");
}

function onKey(e) {
  if ($("#plan-view").hidden) return;
  const typing = e.target instanceof HTMLElement && (e.target.matches("input, textarea, select") || e.target.isContentEditable);
  if (e.key === "Escape") {
    if (P.tool) { e.preventDefault(); cancelTool(); }
    return;
  }
  if (typing || !(e.ctrlKey || e.metaKey) || e.altKey) return; // a field's own undo stays the field's
  const k = e.key.toLowerCase();
  if (k === "z" && !e.shiftKey) { e.preventDefault(); undo(); } else if ((k === "z" && e.shiftKey) || k === "y") { e.preventDefault(); redo(); }
}

/** Escape: the drawing under way is dropped (nothing was added), the tool is put down. */
function cancelTool() {
  if (!P.tool) return;
  setTool(P.tool);
  $("#plan-tool-hint").textContent = "Cancelled. Drag vertices to move them, drag a mid-edge handle to insert one, right-click a vertex to delete it.";
}

function historyButtons() {
  $("#plan-undo").disabled = !P.undo.length;
  $("#plan-redo").disabled = !P.redo.length;
}

/** Record the editor's scenario after a change (nothing if it is the same). */
function remember() {
  let now;
  try { now = JSON.stringify(buildScenario()); } catch { return; }
  if (now === P.now) return;
  if (P.now !== null) P.undo.push(P.now);
  if (P.undo.length > HISTORY_MAX) P.undo.shift();
  P.redo = [];
  P.now = now;
  historyButtons();
}

function restore(json) {
  P.now = json;
  const keep = { id: P.id, name: $("#plan-name").value };
  loadScenario(JSON.parse(json), { ...keep, keepView: true, keepHistory: true });
  P.dirty = true;
  historyButtons();
}

export function undo() {
  if (P.tool) cancelTool();
  if (!P.undo.length) return;
  P.redo.push(P.now);
  restore(P.undo.pop());
}

export function redo() {
  if (P.tool) cancelTool();
  if (!P.redo.length) return;
  P.undo.push(P.now);
  restore(P.redo.pop());
}

function setTool(tool) {
  const map = P.m.map;
  map.pm.disableDraw();
  P.tool = P.tool === tool ? null : tool;
  for (const b of document.querySelectorAll("#plan-tools [data-tool]")) b.setAttribute("aria-pressed", String(b.dataset.tool === P.tool));
  $("#plan-map").classList.toggle("placing", ["dock", "boat", "hotspot"].includes(P.tool));
  if (P.tool === "area" || P.tool === "island") {
    map.pm.enableDraw("Polygon", { pathOptions: P.tool === "area" ? AREA_STYLE : ISLAND_STYLE, finishOn: null });
  } else if (P.tool === "spread") {
    map.pm.enableDraw("Rectangle", { pathOptions: { color: "#7fe3ee", dashArray: "4 4", fillOpacity: 0.05 } });
  }
  $("#plan-tool-hint").textContent = {
    area: "Click the vertices of the area; click the first one again to close it.",
    island: "Click the vertices of an island; click the first one again to close it.",
    dock: "Click in the water to place a dock (drag it to move; right-click to delete).",
    boat: "Click in the water to place a boat (drag it to move; right-click to delete).",
    spread: "Drag a rectangle over the water: the boats are spread evenly in it.",
    hotspot: "Click to place a density hotspot; drag its centre, drag the small handle for its spread.",
  }[P.tool] || "Drag vertices to move them, drag a mid-edge handle to insert one, right-click a vertex to delete it.";
}

// --- the scenario <-> the layers -------------------------------------------------------------------------
function editablePolygon(rings, style) {
  const poly = L.polygon(rings.map((r) => r.map(ll)), style).addTo(P.m.map);
  poly.pm.enable(EDIT_OPTS);
  poly.on("pm:edit pm:vertexremoved pm:vertexadded pm:markerdragend", changed);
  return poly;
}

function ringOf(poly) {
  const lls = poly.getLatLngs();
  const ring = Array.isArray(lls[0]) ? lls[0] : lls;
  return ring.map(xy);
}

function markerIcon(kind, label, color) {
  return L.divIcon({ className: `pm-${kind}`, html: `<span style="--c:${color}">${label}</span>`, iconSize: [22, 22], iconAnchor: [11, 11] });
}

function addDock(s) {
  const mk = L.marker(ll(s.position), { draggable: true, icon: markerIcon("dock", "⚓", "#2ecc71"), title: `dock ${s.id}`, keyboard: true, autoPan: true }).addTo(P.m.map);
  const d = { id: s.id, radius_m: s.radius_m ?? 1.0, capacity: s.capacity, mk, circle: L.circle(ll(s.position), { radius: s.radius_m ?? 1, color: "#2ecc71", weight: 1, fillOpacity: 0.12, interactive: false }).addTo(P.m.map) };
  mk.on("drag", () => d.circle.setLatLng(mk.getLatLng()));
  mk.on("dragend", changed);
  mk.on("contextmenu", () => { removeDock(d); changed(); });
  P.docks.push(d);
  return d;
}

function removeDock(d) {
  P.m.map.removeLayer(d.mk);
  P.m.map.removeLayer(d.circle);
  P.docks = P.docks.filter((x) => x !== d);
}

function addBoat(v) {
  const mk = L.marker(ll(v.position), { draggable: true, icon: markerIcon("boat", "▲", "#ff7043"), title: `boat ${v.id}`, keyboard: true, autoPan: true }).addTo(P.m.map);
  const b = { id: v.id, energy_mv: v.energy_mv, station: v.station, heading_rad: v.heading_rad ?? 0, mk };
  mk.on("dragend", changed);
  mk.on("contextmenu", () => { P.m.map.removeLayer(mk); P.boats = P.boats.filter((x) => x !== b); changed(); });
  P.boats.push(b);
  return b;
}

function ellipse(c, sx, sy) {
  const pts = [];
  for (let k = 0; k < 48; k++) { const a = (2 * Math.PI * k) / 48; pts.push(L.latLng(c[1] + sy * Math.sin(a), c[0] + sx * Math.cos(a))); }
  return pts;
}

function addHotspot(g) {
  const h = { weight: g.weight, sigma: [...g.sigma] };
  h.centre = L.marker(ll(g.mean), { draggable: true, icon: markerIcon("hot", "✦", "#ffb300"), title: "density hotspot", keyboard: true }).addTo(P.m.map);
  h.handle = L.marker(ll([g.mean[0] + g.sigma[0], g.mean[1] + g.sigma[1]]), { draggable: true, icon: markerIcon("handle", "", "#ffb300"), title: "hotspot spread (drag)", keyboard: true }).addTo(P.m.map);
  h.shape = L.polygon(ellipse(g.mean, g.sigma[0], g.sigma[1]), { color: "#ffb300", weight: 1, dashArray: "3 3", fillOpacity: 0.08, interactive: false }).addTo(P.m.map);
  const redraw = () => {
    const c = xy(h.centre.getLatLng());
    h.shape.setLatLngs(ellipse(c, h.sigma[0], h.sigma[1]));
  };
  h.centre.on("drag", () => {
    const c = xy(h.centre.getLatLng());
    h.handle.setLatLng(ll([c[0] + h.sigma[0], c[1] + h.sigma[1]]));
    redraw();
  });
  h.handle.on("drag", () => {
    const c = xy(h.centre.getLatLng()), p = xy(h.handle.getLatLng());
    h.sigma = [Math.max(round2(Math.abs(p[0] - c[0])), 0.1), Math.max(round2(Math.abs(p[1] - c[1])), 0.1)];
    redraw();
  });
  for (const mk of [h.centre, h.handle]) mk.on("dragend", changed);
  h.centre.on("contextmenu", () => { removeHotspot(h); changed(); });
  P.hotspots.push(h);
  return h;
}

function removeHotspot(h) {
  for (const l of [h.centre, h.handle, h.shape]) P.m.map.removeLayer(l);
  P.hotspots = P.hotspots.filter((x) => x !== h);
}

function clearLayers() {
  if (P.area) P.m.map.removeLayer(P.area);
  for (const i of P.islands) P.m.map.removeLayer(i);
  for (const d of [...P.docks]) removeDock(d);
  for (const b of P.boats) P.m.map.removeLayer(b.mk);
  for (const h of [...P.hotspots]) removeHotspot(h);
  P.area = null; P.islands = []; P.boats = []; P.marks.clearLayers();
}

/** Show `scenario` in the editor (`id`: the saved plan it is, if any). */
export function loadScenario(scenario, { id = null, name = "", keepView = false, keepHistory = false } = {}) {
  P.sc = structuredClone(scenario);
  P.id = id;
  P.name = name || scenario.name || "plan";
  $("#plan-name").value = P.name;
  $("#plan-id").textContent = id ? `saved plan ${shortId(id)}` : "not saved yet";
  $("#plan-delete").disabled = !id;
  clearLayers();
  const rings = regionRings(P.sc.region);
  if (rings.length) {
    P.area = editablePolygon([rings[0]], AREA_STYLE);
    P.islands = rings.slice(1).map((r) => editablePolygon([r], ISLAND_STYLE));
  }
  for (const s of P.sc.stations || []) addDock(s);
  for (const v of P.sc.vehicles || []) addBoat(v);
  for (const g of (P.sc.density && P.sc.density.components) || []) addHotspot(g);
  const geoReady = P.m.setGeo(P.sc.geo, rings);
  $("#plan-geo").textContent = P.sc.geo ? `geographic origin ${P.sc.geo.lat_deg.toFixed(5)}°, ${P.sc.geo.lon_deg.toFixed(5)}° (${P.sc.geo.projection})` : "local metres (no geographic origin)";
  renderForm();
  renderLists();
  if (!keepView) {
    P.m.fitRings(rings);
    geoReady.then(() => P.m.fitRings(rings));
  }
  P.dirty = false;
  if (!keepHistory) { P.undo = []; P.redo = []; P.now = JSON.stringify(buildScenario()); historyButtons(); }
  scheduleCheck();
}

function nearestDock(p) {
  let best = null, bd = Infinity;
  for (const d of P.docks) {
    const q = xy(d.mk.getLatLng());
    const dist = Math.hypot(q[0] - p[0], q[1] - p[1]);
    if (dist < bd) { bd = dist; best = d; }
  }
  return best;
}

function setPath(obj, path, value) {
  const parts = path.split(".");
  let o = obj;
  for (const p of parts.slice(0, -1)) { if (typeof o[p] !== "object" || o[p] === null) o[p] = {}; o = o[p]; }
  o[parts[parts.length - 1]] = value;
}

function getPath(obj, path) {
  return path.split(".").reduce((o, p) => (o === undefined || o === null ? undefined : o[p]), obj);
}

/** The scenario the editor shows now. */
export function buildScenario() {
  const sc = structuredClone(P.sc || {});
  sc.name = ($("#plan-name").value.trim() || sc.name || "plan").slice(0, 64);
  if (P.area) {
    const holes = P.islands.map(ringOf);
    sc.region = holes.length ? { exterior: ringOf(P.area), holes } : ringOf(P.area);
  }
  sc.stations = P.docks.map((d) => {
    const s = { id: d.id, position: xy(d.mk.getLatLng()), radius_m: d.radius_m };
    if (d.capacity !== undefined) s.capacity = d.capacity;
    return s;
  });
  const e0 = getPath(sc, "battery.e_max_mv") ?? 4200;
  sc.vehicles = P.boats.map((b) => ({
    id: b.id, position: xy(b.mk.getLatLng()), heading_rad: b.heading_rad, energy_mv: b.energy_mv ?? e0,
    station: b.station || (nearestDock(xy(b.mk.getLatLng())) || { id: "" }).id,
  }));
  const floor = (sc.density && sc.density.floor) || 1.0;
  sc.density = P.hotspots.length
    ? { kind: "gaussian_mixture", floor, components: P.hotspots.map((h) => ({ mean: xy(h.centre.getLatLng()), sigma: h.sigma, weight: h.weight })) }
    : { kind: "uniform", floor };
  for (const input of document.querySelectorAll("#plan-form input[data-path]")) {
    const raw = input.value.trim();
    if (raw === "") continue; // left to the default
    const num = Number(raw);
    setPath(sc, input.dataset.path, input.dataset.int ? (Number.isInteger(num) ? num : raw) : (Number.isFinite(num) ? num : raw));
  }
  return sc;
}

function uniqueId(prefix, taken) {
  let k = taken.length + 1;
  while (taken.includes(`${prefix}${k}`)) k += 1;
  return `${prefix}${k}`;
}

function changed() {
  P.dirty = true;
  remember();
  renderLists();
  scheduleCheck();
}

// --- map tools --------------------------------------------------------------------------------------------
function onCreate(e) {
  const layer = e.layer;
  const tool = P.tool;
  if (e.shape === "Rectangle") {
    const b = layer.getBounds();
    P.m.map.removeLayer(layer);
    spreadBoats(Number($("#plan-spread-n").value || 4), [b.getWest(), b.getSouth(), b.getEast(), b.getNorth()]);
    setTool(null);
    return;
  }
  const ring = ringOf(layer);
  P.m.map.removeLayer(layer);
  if (tool === "area") {
    if (P.area) P.m.map.removeLayer(P.area);
    P.area = editablePolygon([ring], AREA_STYLE);
  } else if (tool === "island") {
    P.islands.push(editablePolygon([ring], ISLAND_STYLE));
  }
  setTool(null);
  changed();
}

function inRing(p, ring) {
  let inside = false;
  for (let i = 0, j = ring.length - 1; i < ring.length; j = i++) {
    const [xi, yi] = ring[i], [xj, yj] = ring[j];
    if ((yi > p[1]) !== (yj > p[1]) && p[0] < ((xj - xi) * (p[1] - yi)) / (yj - yi) + xi) inside = !inside;
  }
  return inside;
}

function inWater(p) {
  if (!P.area) return false;
  return inRing(p, ringOf(P.area)) && !P.islands.some((i) => inRing(p, ringOf(i)));
}

/** N boats on an even grid over the water inside the box [x0, y0, x1, y1]. */
export function spreadBoats(n, box) {
  const [x0, y0, x1, y1] = box;
  let step = Math.sqrt(((x1 - x0) * (y1 - y0)) / Math.max(n, 1));
  let pts = [];
  for (let tries = 0; tries < 8 && pts.length < n; tries++, step *= 0.7) {
    pts = [];
    for (let y = y0 + step / 2; y < y1; y += step) for (let x = x0 + step / 2; x < x1; x += step) if (inWater([x, y])) pts.push([round2(x), round2(y)]);
  }
  if (pts.length < n) { toast("Not enough water there", `only ${pts.length} of ${n} boats fit in the box`, "err"); }
  const pick = pts.length <= n ? pts : Array.from({ length: n }, (_, k) => pts[Math.floor((k * pts.length) / n)]);
  const e0 = getPath(P.sc, "battery.e_max_mv") ?? 4200;
  for (const p of pick) {
    const dock = nearestDock(p);
    addBoat({ id: uniqueId("rsv", P.boats.map((b) => b.id)), position: p, energy_mv: e0, station: dock ? dock.id : "" });
  }
  changed();
}

function onMapClick(e) {
  const p = xy(e.latlng);
  if (P.tool === "dock") {
    addDock({ id: uniqueId("dock", P.docks.map((d) => d.id)), position: p, radius_m: 1.0 });
  } else if (P.tool === "boat") {
    const dock = nearestDock(p);
    addBoat({ id: uniqueId("rsv", P.boats.map((b) => b.id)), position: p, energy_mv: getPath(P.sc, "battery.e_max_mv") ?? 4200, station: dock ? dock.id : "" });
  } else if (P.tool === "hotspot") {
    const rings = regionRings(buildScenario().region);
    const xs = rings[0] ? rings[0].map((q) => q[0]) : [0, 100];
    const s = round2(Math.max(1, (Math.max(...xs) - Math.min(...xs)) / 10));
    addHotspot({ mean: p, sigma: [s, s], weight: 3.0 });
  } else {
    return;
  }
  changed();
}

// --- side lists (docks, boats, hotspots) and the schema form -----------------------------------------------
function numInput(value, { label, min, step = "any", onchange, cls = "" }) {
  const input = el("input", { type: "number", step, value: value ?? "", min: min ?? null, "aria-label": label, class: cls });
  input.addEventListener("change", () => onchange(input.value === "" ? null : Number(input.value)));
  return input;
}

function renderLists() {
  const docks = $("#plan-docks");
  docks.replaceChildren(...P.docks.map((d, k) => el("li", { "data-dock": d.id, "data-k": String(k) },
    el("span", { class: "mono", text: d.id }),
    el("label", { class: "inline" }, "r ", numInput(d.radius_m, { label: `dock ${d.id} radius (m)`, min: "0", onchange: (v) => { d.radius_m = v; d.circle.setRadius(v || 0.1); changed(); } }), " m"),
    el("button", { class: "btn btn-small btn-ghost", type: "button", "aria-label": `delete dock ${d.id}`, text: "✕", onclick: () => { removeDock(d); changed(); } }))));
  $("#plan-docks-count").textContent = `${P.docks.length}`;
  const boats = $("#plan-boats");
  boats.replaceChildren(...P.boats.map((b, k) => {
    const sel = el("select", { "aria-label": `boat ${b.id} dock` }, ...P.docks.map((d) => el("option", { value: d.id, text: d.id })));
    if (!P.docks.some((d) => d.id === b.station) && P.docks.length) b.station = nearestDock(xy(b.mk.getLatLng())).id;
    sel.value = b.station;
    sel.addEventListener("change", () => { b.station = sel.value; changed(); });
    return el("li", { "data-boat": b.id, "data-k": String(k) },
      el("span", { class: "mono", text: b.id }),
      el("label", { class: "inline" }, "E₀ ", numInput(b.energy_mv, { label: `boat ${b.id} initial energy (mV)`, cls: "energy", onchange: (v) => { b.energy_mv = v; changed(); } }), " mV"),
      sel,
      el("button", { class: "btn btn-small btn-ghost", type: "button", "aria-label": `delete boat ${b.id}`, text: "✕", onclick: () => { P.m.map.removeLayer(b.mk); P.boats = P.boats.filter((x) => x !== b); changed(); } }));
  }));
  $("#plan-boats-count").textContent = `${P.boats.length}`;
  const hs = $("#plan-hotspots");
  hs.replaceChildren(...P.hotspots.map((h, k) => el("li", { "data-k": String(k) },
    el("span", { class: "mono", text: `#${k}` }),
    el("label", { class: "inline" }, "w ", numInput(h.weight, { label: `hotspot ${k} weight`, min: "0", onchange: (v) => { h.weight = v; changed(); } })),
    el("span", { class: "muted small mono", text: `σ ${h.sigma[0]} × ${h.sigma[1]} m` }),
    el("button", { class: "btn btn-small btn-ghost", type: "button", "aria-label": `delete hotspot ${k}`, text: "✕", onclick: () => { removeHotspot(h); changed(); } }))));
  $("#plan-summary").textContent = `${P.islands.length} island(s) · ${P.docks.length} dock(s) · ${P.boats.length} boat(s) · ${P.hotspots.length} hotspot(s)`;
}

function deref(node) {
  if (!node) return node;
  if (node.$ref) return P.schema.$defs[node.$ref.split("/").pop()];
  if (node.anyOf) {
    const ref = node.anyOf.find((n) => n.$ref);
    if (ref) return deref(ref);
    const num = node.anyOf.find((n) => n.type === "number" || n.type === "integer");
    if (num) return { ...node, ...num, nullable: true };
  }
  if (node.allOf && node.allOf.length === 1) return { ...node, ...deref(node.allOf[0]) };
  return node;
}

function unitOf(name) {
  for (const [suffix, unit] of UNITS) if (name.endsWith(suffix)) return unit;
  return "";
}

function rangeText(p) {
  const lo = p.minimum !== undefined ? `[${p.minimum}` : p.exclusiveMinimum !== undefined ? `(${p.exclusiveMinimum}` : "(−∞";
  const hi = p.maximum !== undefined ? `${p.maximum}]` : p.exclusiveMaximum !== undefined ? `${p.exclusiveMaximum})` : "∞)";
  return `${lo}, ${hi}`;
}

function fields(path) {
  // Numeric fields at `path` ("duration_s" or an object "gains.guidance"): [{path, name, prop}].
  let node = P.schema;
  const parts = path.split(".");
  for (const part of parts) {
    node = deref(node);
    if (!node || !node.properties || !node.properties[part]) return [];
    node = node.properties[part];
  }
  const resolved = deref(node);
  if (resolved && resolved.properties) {
    return Object.entries(resolved.properties).map(([k, p]) => ({ path: `${path}.${k}`, name: k, prop: deref(p) }))
      .filter((f) => f.prop && (f.prop.type === "number" || f.prop.type === "integer"));
  }
  return resolved && (resolved.type === "number" || resolved.type === "integer") ? [{ path, name: parts[parts.length - 1], prop: resolved }] : [];
}

function renderForm() {
  const form = $("#plan-form");
  if (!P.schema) { form.replaceChildren(el("p", { class: "muted", text: "The schema is not loaded." })); return; }
  const out = [];
  for (const [title, paths] of FORM_SECTIONS) {
    const rows = paths.flatMap(fields);
    if (!rows.length) continue;
    const fs = el("fieldset", { class: "schema-group" }, el("legend", { text: title }));
    for (const f of rows) {
      const p = f.prop;
      const unit = p.unit === "—" ? "" : p.unit || unitOf(f.name); // the schema's unit, else the name's suffix
      const value = getPath(P.sc, f.path);
      const id = `pf-${f.path.replaceAll(".", "-")}`;
      const input = el("input", {
        id, type: "number", step: p.type === "integer" ? "1" : "any", "data-path": f.path, "data-int": p.type === "integer" ? "1" : null,
        value: value ?? "", placeholder: p.default !== undefined && p.default !== null ? String(p.default) : "",
        min: p.minimum ?? null, max: p.maximum ?? null, title: p.description || null,
      });
      input.addEventListener("change", changed);
      const hint = `${p.description ? `${p.description} · ` : ""}default ${p.default ?? "none"} · range ${rangeText(p)}${unit ? ` ${unit}` : ""}`;
      fs.append(el("div", { class: "schema-field", "data-field": f.path },
        el("label", { for: id }, el("code", { text: f.name }), unit ? el("span", { class: "unit", text: ` (${unit})` }) : ""),
        input,
        el("small", { class: "hint", text: hint }),
        el("small", { class: "field-error", role: "alert", hidden: true })));
    }
    out.push(fs);
  }
  form.replaceChildren(...out);
}

// --- checks: 422 and plan-time warnings on the map and next to the fields -----------------------------------
function scheduleCheck() {
  clearTimeout(P.checkTimer);
  P.checkTimer = setTimeout(check, CHECK_DEBOUNCE_MS);
}

function clearMarks() {
  P.marks.clearLayers();
  for (const n of document.querySelectorAll("#plan-view .invalid, #plan-view .warn")) n.classList.remove("invalid", "warn");
  for (const n of document.querySelectorAll("#plan-form .field-error")) { n.hidden = true; n.textContent = ""; }
  for (const b of P.boats) b.mk.getElement()?.classList.remove("invalid", "warn");
  for (const d of P.docks) d.mk.getElement()?.classList.remove("invalid", "warn");
}

function markAt(p, msg, level) {
  const color = level === "danger" || level === "error" ? "#e74c3c" : "#ffb300";
  P.marks.addLayer(L.circleMarker(ll(p), { radius: 13, color, weight: 3, fill: false, className: `mark-${level}` }).bindTooltip(msg, { permanent: level === "error", direction: "right", className: `tip-${level}` }));
}

function mark(loc, msg, level) {
  // `loc` without "body"/"scenario": ["vehicles", 3, "energy_mv"], ["region", "exterior", 2], ["gains", ...].
  const [head, k, ...rest] = loc;
  const cls = level === "warning" ? "warn" : "invalid";
  if (head === "vehicles" && Number.isInteger(k) && P.boats[k]) {
    const b = P.boats[k];
    b.mk.getElement()?.classList.add(cls);
    markAt(xy(b.mk.getLatLng()), `${b.id}: ${msg}`, level);
    const row = document.querySelector(`#plan-boats li[data-k="${k}"]`);
    if (row) { row.classList.add(cls); row.title = msg; if (rest[0] === "energy_mv") row.querySelector("input.energy")?.classList.add(cls); }
    return true;
  }
  if (head === "stations" && Number.isInteger(k) && P.docks[k]) {
    const d = P.docks[k];
    d.mk.getElement()?.classList.add(cls);
    markAt(xy(d.mk.getLatLng()), `${d.id}: ${msg}`, level);
    document.querySelector(`#plan-docks li[data-k="${k}"]`)?.classList.add(cls);
    return true;
  }
  if (head === "density" && k === "components" && P.hotspots[rest[0]]) {
    markAt(xy(P.hotspots[rest[0]].centre.getLatLng()), msg, level);
    return true;
  }
  if (head === "region") {
    const rings = [P.area, ...P.islands].filter(Boolean).map(ringOf);
    let ring = rings[0], vi = k;
    if (k === "exterior") vi = rest[0];
    if (k === "holes") { ring = rings[1 + rest[0]]; vi = rest[1]; }
    if (ring && Number.isInteger(vi) && ring[vi]) markAt(ring[vi], msg, level);
    else if (ring) markAt(ring[0], msg, level);
    return true;
  }
  const path = loc.join(".");
  const field = document.querySelector(`#plan-form [data-field="${CSS.escape(path)}"]`);
  if (field) {
    field.querySelector("input").classList.add(cls);
    const err = field.querySelector(".field-error");
    err.textContent = msg;
    err.hidden = false;
    return true;
  }
  return false;
}

async function check() {
  const seq = ++P.checkSeq;
  const box = $("#plan-errors");
  let sc;
  try { sc = buildScenario(); } catch (err) { return; }
  try {
    const res = await api("/api/scenarios/check", { method: "POST", body: { scenario: sc } });
    if (seq !== P.checkSeq) return;
    clearMarks();
    box.hidden = true;
    P.warnings = res.warnings;
    // Feasibility findings next to the warnings: infeasible ones in red (a run is refused), doubtful in amber.
    const findings = (res.findings || []).map((f) => ({ loc: f.loc, msg: f.msg, at: f.location, level: f.severity === "infeasible" ? "danger" : "warning" }));
    showWarnings([...res.warnings, ...findings]);
    for (const s of res.one_way || []) {
      P.marks.addLayer(L.polyline(s.path.map(ll), { color: "#ffb300", weight: 5, opacity: 0.8, dashArray: "8 6", className: "one-way" })
        .bindTooltip(`one-way: ${s.width_m} m wide, two-way needs ${s.needed_m} m`, { sticky: true }));
    }
  } catch (err) {
    if (seq !== P.checkSeq) return;
    clearMarks();
    showWarnings([]);
    showErrors(err, box);
  }
}

function showErrors(err, box) {
  const general = [];
  if (err instanceof ApiError && Array.isArray(err.detail)) {
    for (const e of err.detail) {
      const loc = (e.loc || []).filter((p, i) => !(i === 0 && p === "body") && !(i === 1 && p === "scenario"));
      if (!mark(loc, e.msg, "error")) general.push(e);
    }
  }
  if (general.length || !(err instanceof ApiError && Array.isArray(err.detail))) {
    box.replaceChildren(general.length ? errorNode(new ApiError(422, general), "") : errorNode(err));
  } else {
    box.replaceChildren(el("b", { text: `Invalid plan: ${err.detail.map((e) => `${fieldOf(e).replace(/^scenario\./, "")}: ${e.msg}`).join("; ")}` }));
  }
  box.hidden = false;
}

function showWarnings(warnings) {
  const ul = $("#plan-warnings");
  ul.replaceChildren(...warnings.map((w) => el("li", { class: `w-${w.level}` }, el("b", { text: w.level === "danger" ? "Danger: " : "Warning: " }), w.msg)));
  ul.hidden = !warnings.length;
  for (const w of warnings) {
    const level = w.level === "danger" ? "danger" : "warning";
    // A finding about the water or the fleet is marked where it is, not at the region's first vertex.
    if (w.at && (w.loc[0] === "region" || w.loc.length < 2)) markAt(w.at, w.msg, level);
    else mark(w.loc, w.msg, level);
  }
}

// --- saving, files, running -----------------------------------------------------------------------------------
async function savePlan(asNew) {
  const sc = buildScenario();
  const name = $("#plan-name").value.trim() || sc.name;
  const box = $("#plan-errors");
  try {
    const plan = P.id && !asNew
      ? await api(`/api/scenarios/${P.id}`, { method: "PUT", body: { name, scenario: sc } })
      : await api("/api/scenarios", { method: "POST", body: { name, scenario: sc } });
    P.id = plan.id;
    P.dirty = false;
    $("#plan-id").textContent = `saved plan ${shortId(plan.id)}`;
    $("#plan-delete").disabled = false;
    history.replaceState(null, "", `${location.search}#plan=${plan.id}`);
    box.hidden = true;
    toast("Plan saved", `${plan.name} · ${shortId(plan.id)}`, "ok");
    if (P.onSaved) P.onSaved(plan);
  } catch (err) {
    clearMarks();
    showErrors(err, box);
    toast("Plan not saved", errorText(err), "err");
  }
}

async function deletePlan() {
  if (!P.id || !confirm(`Delete the plan "${$("#plan-name").value}"?`)) return;
  try {
    await api(`/api/scenarios/${P.id}`, { method: "DELETE" });
    toast("Plan deleted", "", "ok");
    P.id = null;
    $("#plan-id").textContent = "not saved yet";
    $("#plan-delete").disabled = true;
    if (P.onSaved) P.onSaved(null);
  } catch (err) { toast("Delete refused", errorText(err), "err"); }
}

async function downloadGeojson() {
  if (P.id && !P.dirty) {
    try {
      const gj = await api(`/api/scenarios/${P.id}/geojson`);
      download(`${fileName()}.geojson`, JSON.stringify(gj, null, 2), "application/geo+json");
      return;
    } catch (err) { toast("GeoJSON export failed", errorText(err), "err"); return; }
  }
  // Unsaved: local metres, with the scenario for a lossless re-upload.
  const sc = buildScenario();
  const closed = (r) => [...r, r[0]];
  const gj = {
    type: "FeatureCollection", properties: { crs: "local-metres", name: sc.name },
    features: [
      { type: "Feature", properties: { kind: "water", name: sc.name }, geometry: { type: "Polygon", coordinates: regionRings(sc.region).map(closed) } },
      ...sc.stations.map((s) => ({ type: "Feature", properties: { kind: "dock", id: s.id, radius_m: s.radius_m }, geometry: { type: "Point", coordinates: s.position } })),
      ...sc.vehicles.map((v) => ({ type: "Feature", properties: { kind: "boat", id: v.id, energy_mv: v.energy_mv, station: v.station }, geometry: { type: "Point", coordinates: v.position } })),
    ],
    scenario: sc,
  };
  download(`${fileName()}.geojson`, JSON.stringify(gj, null, 2), "application/geo+json");
}

/** The area of a coastline import: typed lon0,lat0,lon1,lat1, else the map's view on a charted map. */
function coastBbox() {
  const typed = $("#plan-coast-bbox").value.trim();
  if (typed) {
    const v = typed.split(",").map(Number);
    return v.length === 4 && v.every(Number.isFinite) ? v : null;
  }
  const crs = P.m.map.options.crs;
  if (!crs.rsvChart) return null;
  const b = P.m.map.getBounds();
  const [lon0, lat0] = chartLonLat(crs, b.getWest(), b.getSouth());
  const [lon1, lat1] = chartLonLat(crs, b.getEast(), b.getNorth());
  return [lon0, lat0, lon1, lat1].map((x) => +x.toFixed(6));
}

async function importCoast(ev) {
  const file = ev.target.files[0];
  ev.target.value = "";
  if (!file) return;
  const bbox = coastBbox();
  if (!bbox) { toast("Where is the coast?", "Give the area as lon0,lat0,lon1,lat1 (or open a plan with a geographic origin: the map view is used).", "err"); $("#plan-coast-bbox").focus(); return; }
  const bytes = new Uint8Array(await file.arrayBuffer());
  let bin = "";
  for (let i = 0; i < bytes.length; i += 0x8000) bin += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
  let res;
  try {
    res = await api("/api/coast/import", { method: "POST", body: { filename: file.name, data_base64: btoa(bin), bbox, kind: $("#plan-coast-kind").value, max_vertices: 500 } });
  } catch (err) { toast("Coastline refused", errorText(err), "err"); return; }
  const sc = buildScenario();
  sc.region = res.region;
  sc.geo = res.geo;
  toast("Coastline imported", `${res.n_vertices} vertices, ${res.region.holes.length} islands${res.notes.length ? ` · ${res.notes.join(" · ")}` : ""}`, "ok");
  try {
    const checked = await api("/api/scenarios/check", { method: "POST", body: { scenario: sc } });
    loadScenario(checked.scenario, { id: P.id, name: P.name, keepHistory: true });
  } catch (err) {
    loadScenario(sc, { id: P.id, name: P.name, keepHistory: true });
    showErrors(err, $("#plan-errors"));
  }
  remember(); // an import is one step back
  P.dirty = true;
}

async function upload(ev) {
  const file = ev.target.files[0];
  ev.target.value = "";
  if (!file) return;
  let data;
  try { data = JSON.parse(await file.text()); } catch (err) { toast("Not a JSON file", String(err.message), "err"); return; }
  let sc;
  if (data && data.type === "FeatureCollection" && data.scenario) {
    sc = data.scenario; // our own export: exact
  } else if (data && (data.type === "FeatureCollection" || data.type === "Feature" || data.type === "Polygon")) {
    // A GeoJSON water polygon in lon/lat: the server projects it (the current docks and boats are dropped).
    const feature = data.type === "FeatureCollection" ? data.features.find((f) => f.geometry && f.geometry.type === "Polygon") : data;
    if (!feature) { toast("No polygon in the file", "a GeoJSON Polygon of the water is needed", "err"); return; }
    try {
      const res = await api("/api/scenarios/geojson", { method: "POST", body: { geojson: data, name: file.name.replace(/\.[^.]*$/, "") } });
      sc = res.scenario;
    } catch (err) {
      toast("GeoJSON refused", errorText(err), "err");
      return;
    }
  } else {
    sc = data;
  }
  // Fill defaults (an uploaded scenario may leave gains etc. out) through the server's validation.
  try {
    const res = await api("/api/scenarios/check", { method: "POST", body: { scenario: sc } });
    loadScenario(res.scenario, { name: sc.name });
  } catch (err) {
    loadScenario({ ...sc }, { name: sc.name });
    showErrors(err, $("#plan-errors"));
  }
  toast("Scenario loaded", file.name, "ok");
}

async function runPlan(mode) {
  const box = $("#plan-errors");
  try {
    const body = P.id && !P.dirty ? { plan: P.id, mode, speed: mode === "live" ? Number($("#speed").value || 5) : 1 }
      : { scenario: buildScenario(), name: $("#plan-name").value.trim() || undefined, mode, speed: mode === "live" ? Number($("#speed").value || 5) : 1 };
    const run = await api("/api/runs", { method: "POST", body });
    toast("Run started", `${run.name} · ${shortId(run.id)} (${run.mode})`, "ok");
    if (P.onRun) P.onRun(run);
  } catch (err) {
    clearMarks();
    showErrors(err, box);
  }
}

export async function newFromPreset(name) {
  if (!name) return;
  try {
    const sc = await api(`/api/presets/${encodeURIComponent(name === BLANK ? "paper" : name)}`);
    if (name === BLANK) { // the paper preset's parameters, nothing drawn yet
      sc.region = []; sc.stations = []; sc.vehicles = []; sc.density = { kind: "uniform", floor: 1.0 }; sc.name = "new plan";
      delete sc.geo;
    }
    loadScenario(sc, { name: name === BLANK ? "new plan" : `${name} plan` });
  } catch (err) { toast("Could not load the preset", errorText(err), "err"); }
  $("#plan-new").value = "";
}

export async function openPlan(id) {
  const plan = await api(`/api/scenarios/${id}`);
  loadScenario(plan.scenario, { id: plan.id, name: plan.name });
  return plan;
}

export function planDirty() { return P.dirty; }
