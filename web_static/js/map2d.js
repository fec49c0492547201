// The 2D map of the dashboard: Leaflet (vendored) in a metric CRS (L.CRS.Simple: 1 unit = 1 m, x east,
// y north), with a scale bar, a grid, cursor coordinates (and lon/lat when the scenario has a geographic
// origin), an optional basemap tile URL, and a fleet layer drawing frames (live or review).

/* global L */
import { api as fetchJson } from "./common.js";
import { display, marginLevel, modeLabel } from "./state.js";

export const ll = (p) => L.latLng(p[1], p[0]);
export const xy = (latlng) => [round2(latlng.lng), round2(latlng.lat)];
export const round2 = (v) => Math.round(v * 100) / 100;

const EARTH_RADIUS_M = 6371008.8;

/** Colour of the i-th vehicle: the served palette, then golden-angle hues (server/display.py's vehicle_color). */
export function vehicleColor(i) {
  if (i < display.vehicle_palette.length) return display.vehicle_palette[i];
  return `hsl(${(i * 137.508) % 360}, 65%, 60%)`;
}

/** The rings of a scenario's region: [exterior, ...holes] (a plain list of points has no holes). */
export function regionRings(region) {
  if (!region) return [];
  if (Array.isArray(region)) return [region];
  if (region.exterior) return [region.exterior, ...(region.holes || [])];
  return [];
}

// --- the real map: the plan's metric frame on web-mercator tiles ------------------------------------------
// The page never projects. For a plan with a geographic origin the server (pyproj) sends a chart of the plan's
// frame in web-mercator metres (GET /api/geo/chart: cubic polynomials each way, error measured, well under a
// millimetre over a harbour); the map's CRS draws local metres through it, so Leaflet's "latlng" stays
// (y, x) in metres as in the metric map, geometry is sent as it is drawn, and XYZ tiles line up.

/** Server defaults of the basemap (GET /api/config): an XYZ URL template (null: none) and its attribution. */
export const basemapDefaults = { url: null, attribution: "" };
const BASEMAP_KEY = "rsv.basemap"; // the page's choice: "" the server's, "none" off, else a URL template
const TILE_ERRORS_BEFORE_OFF = 6; // failed tiles (and none loaded) before the basemap is given up (offline)

const chartTerms = (u, v) => [1, u, v, u * u, u * v, v * v, u * u * u, u * u * v, u * v * v, v * v * v];
const dot = (a, t) => { let s = 0; for (let i = 0; i < a.length; i++) s += a[i] * t[i]; return s; };

/** A Leaflet CRS whose latlng is local metres (lat = y, lng = x), laid on web-mercator pixels by `c`. */
export function chartCrs(c) {
  const [cx, cy] = c.local_center, [mx, my] = c.merc_center, ls = c.local_scale_m, ms = c.merc_scale_m;
  const projection = {
    project(latlng) {
      const t = chartTerms((latlng.lng - cx) / ls, (latlng.lat - cy) / ls);
      return L.point(mx + ms * dot(c.forward[0], t), my + ms * dot(c.forward[1], t));
    },
    unproject(p) {
      const t = chartTerms((p.x - mx) / ms, (p.y - my) / ms);
      return L.latLng(cy + ls * dot(c.inverse[1], t), cx + ls * dot(c.inverse[0], t));
    },
    bounds: L.CRS.EPSG3857.projection.bounds,
  };
  return L.extend({}, L.CRS, {
    code: "rsv:local-on-3857", projection, transformation: L.CRS.EPSG3857.transformation, infinite: true,
    distance: L.CRS.Simple.distance, rsvChart: c,
  });
}

/** lon/lat (degrees) of local metres on a charted map: web mercator's own inverse of the charted point. */
export function chartLonLat(crs, x, y) {
  const ll = L.CRS.EPSG3857.projection.unproject(crs.projection.project(L.latLng(y, x)));
  return [ll.lng, ll.lat];
}

// Circles keep their radius in local metres on a charted map (Leaflet would take it in web-mercator metres).
const circleProject = L.Circle.prototype._project;
L.Circle.prototype._project = function project() {
  if (!this._map.options.crs.rsvChart) { circleProject.call(this); return; }
  const far = L.latLng(this._latlng.lat, this._latlng.lng - this._mRadius);
  this._point = this._map.latLngToLayerPoint(this._latlng);
  this._radius = this._point.x - this._map.latLngToLayerPoint(far).x;
  this._radiusY = this._radius;
  this._updateBounds();
};

function niceStep(span) {
  const raw = span / 8;
  const p = 10 ** Math.floor(Math.log10(raw));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

/** A Leaflet map in `container` (metric, or charted on web mercator with setGeo): {map, setGeo, setBasemap, fitRings}. */
export function createMap(container, { basemapUrl = "" } = {}) {
  const map = L.map(container, {
    crs: L.CRS.Simple, minZoom: -6, maxZoom: 8, zoomSnap: 0.25, zoomDelta: 0.5,
    attributionControl: false, preferCanvas: false, keyboard: true,
  });
  map.setView([50, 50], 1);
  L.control.scale({ imperial: false, metric: true, maxWidth: 160, position: "bottomleft" }).addTo(map);

  // Grid: lines every "nice" step for the view, redrawn on pan/zoom.
  const grid = L.layerGroup().addTo(map);
  const drawGrid = () => {
    grid.clearLayers();
    const b = map.getBounds();
    const step = niceStep(Math.max(b.getEast() - b.getWest(), 1e-6));
    const style = { color: "#8ea4bd", weight: 1, opacity: 0.13, interactive: false };
    for (let x = Math.ceil(b.getWest() / step) * step; x <= b.getEast(); x += step) {
      grid.addLayer(L.polyline([[b.getSouth(), x], [b.getNorth(), x]], style));
    }
    for (let y = Math.ceil(b.getSouth() / step) * step; y <= b.getNorth(); y += step) {
      grid.addLayer(L.polyline([[y, b.getWest()], [y, b.getEast()]], style));
    }
  };
  map.on("moveend zoomend resize", drawGrid);

  // Cursor coordinates (m, and lon/lat on a charted map).
  const Cursor = L.Control.extend({
    onAdd() {
      const d = L.DomUtil.create("div", "map-cursor mono");
      d.setAttribute("aria-live", "off");
      d.textContent = "x —, y —";
      return d;
    },
  });
  const cursor = new Cursor({ position: "bottomright" }).addTo(map);
  map.on("mousemove", (e) => {
    const [x, y] = xy(e.latlng);
    let text = `x ${x.toFixed(1)} m, y ${y.toFixed(1)} m`;
    if (map.options.crs.rsvChart) {
      const [lon, lat] = chartLonLat(map.options.crs, x, y);
      text += ` · ${lat.toFixed(6)}°, ${lon.toFixed(6)}°`;
    }
    cursor.getContainer().textContent = text;
  });
  const attribution = L.control.attribution({ prefix: false });
  const note = L.DomUtil.create("div", "map-note small");
  note.hidden = true;
  container.append(note);

  let basemap = null;
  let basemapAsk = 0;
  let geoKey = "";
  let chart = null;
  const setCrs = (crs) => {
    if (map.options.crs === crs) return;
    const centre = map.getCenter();
    map.options.crs = crs;
    const geo = !!crs.rsvChart;
    map.setMinZoom(geo ? 1 : -6);
    map.setMaxZoom(geo ? 23 : 8);
    map._resetView(centre, geo ? 17 : 1, true); // Leaflet has no public CRS switch; layers re-project on viewreset
  };
  const chosenUrl = () => {
    const own = (localStorage.getItem(BASEMAP_KEY) || "").trim();
    if (own.toLowerCase() === "none") return null;
    return own || null;
  };
  const api = {
    map,
    get chart() { return chart; },
    /** The plan's geographic origin (or none) and the area it covers: a charted map with its basemap, or the
     * metric one. Resolves once the map is in its new frame. */
    async setGeo(g, rings = []) {
      const pts = rings.flat();
      const key = g && pts.length ? JSON.stringify([g, pts.length ? [Math.min(...pts.map((p) => p[0])), Math.min(...pts.map((p) => p[1])), Math.max(...pts.map((p) => p[0])), Math.max(...pts.map((p) => p[1]))] : []]) : "";
      if (key === geoKey) return;
      geoKey = key;
      if (!key) { chart = null; setCrs(L.CRS.Simple); api.setBasemap(chosenUrl()); return; }
      const box = JSON.parse(key)[1].map((v) => v.toFixed(1)).join(",");
      try {
        chart = await fetchJson(`/api/geo/chart?lon_deg=${g.lon_deg}&lat_deg=${g.lat_deg}&projection=${g.projection || "aeqd"}&bbox=${box}`);
      } catch { chart = null; }
      if (key !== geoKey) return; // another area was asked for meanwhile
      setCrs(chart ? chartCrs(chart) : L.CRS.Simple);
      api.setBasemap(chosenUrl());
    },
    /** The basemap of a charted map: `url` (an XYZ template), else the server's default; "none" turns it off.
     * A plan without a geographic origin has none (its metres are not on the Earth). */
    setBasemap(url) {
      if (basemap) { map.removeLayer(basemap); basemap = null; }
      map.removeControl(attribution);
      note.hidden = true;
      const off = (localStorage.getItem(BASEMAP_KEY) || "").trim().toLowerCase() === "none";
      const template = off || !map.options.crs.rsvChart ? null : (url && url.toLowerCase() !== "none" ? url : basemapDefaults.url);
      if (!template) return;
      const own = template !== basemapDefaults.url;
      const wanted = ++basemapAsk;
      // One tile first: offline (or a wrong URL) that is one failed request and a note, not a screenful of them.
      const z = Math.min(Math.round(map.getZoom()), 19);
      const pt = map.options.crs.latLngToPoint(map.getCenter(), z);
      const probe = new Image();
      const fail = () => {
        if (wanted !== basemapAsk) return;
        note.textContent = "basemap unreachable: grid only";
        note.hidden = false;
      };
      probe.onerror = fail;
      probe.onload = () => {
        if (wanted !== basemapAsk) return;
        basemap = L.tileLayer(template, { maxNativeZoom: 19, maxZoom: 23, attribution: own ? "" : basemapDefaults.attribution });
        let loaded = 0, failed = 0;
        const layer = basemap;
        basemap.on("tileload", () => { loaded += 1; });
        basemap.on("tileerror", () => { // gone offline since: give it up after a few
          failed += 1;
          if (failed >= TILE_ERRORS_BEFORE_OFF && failed > loaded && basemap === layer) { map.removeLayer(layer); basemap = null; fail(); }
        });
        basemap.addTo(map).bringToBack();
        attribution.addTo(map); // shows the layer's attribution
      };
      probe.src = L.Util.template(template, { x: Math.floor(pt.x / 256), y: Math.floor(pt.y / 256), z, s: "a", r: "" });
    },
    fitRings(rings) {
      const pts = rings.flat();
      if (!pts.length) return;
      map.fitBounds(L.latLngBounds(pts.map(ll)), { padding: [24, 24], animate: false });
      drawGrid();
    },
    redraw: drawGrid,
  };
  api.setBasemap(basemapUrl || chosenUrl());
  setTimeout(() => { map.invalidateSize(); drawGrid(); }, 0);
  return api;
}

function boatShape(x, y, psi, size) {
  const c = Math.cos(psi), s = Math.sin(psi);
  const pt = (u, v) => L.latLng(y + u * s + v * c, x + u * c - v * s);
  return [pt(size, 0), pt(-0.7 * size, 0.55 * size), pt(-0.4 * size, 0), pt(-0.7 * size, -0.55 * size)];
}

/** Draws frames ({vehicles, cells, stations, trails?}) on `m` (from createMap); update(frame, scenario). */
export function createFleetLayer(m, opts = {}) {
  const map = m.map;
  const groups = {
    region: L.layerGroup().addTo(map),
    clearance: L.layerGroup().addTo(map),
    density: L.layerGroup().addTo(map),
    cells: L.layerGroup().addTo(map),
    centroids: L.layerGroup().addTo(map),
    routes: L.layerGroup().addTo(map),
    narrows: L.layerGroup().addTo(map),
    stations: L.layerGroup().addTo(map),
    trails: L.layerGroup().addTo(map),
    boats: L.layerGroup().addTo(map),
  };
  // What the 3D view shows, in 2D: clearance band, planned routes, hotspots, centroids, labels, a legend.
  let labels = localStorage.getItem("rsv.labels") !== "off";
  let clearanceM = 0;
  let coast = [];
  const routes = new Map();
  let densityKey = "";
  let centroidsKey = null;
  // Live edits from the map (a live run's hotspots and docks): `editor` holds the callbacks while it may edit.
  let editor = null;
  let adding = false;
  let lastFrame = null, lastScenario = null;
  const editBar = opts.editBar || null; // the bar above the map: "Add hotspot", a hint, the last edit's answer
  const EDIT_HINT = "drag a hotspot or dock to move it; click one for its values; right-click a hotspot to remove it";
  if (editBar) editBar.querySelector(".add-hot").addEventListener("click", () => setAdding(!adding));
  const setAdding = (on) => {
    adding = on && !!editor;
    const b = editBar && editBar.querySelector(".add-hot");
    if (b) b.setAttribute("aria-pressed", String(adding));
    if (editBar) editBar.querySelector(".edit-hint").textContent = adding ? "click (tap) the water to place the hotspot" : editor ? EDIT_HINT : "map edits: a live run only";
    map.getContainer().classList.toggle("placing", adding);
  };
  map.on("click", (e) => {
    if (!editor || !adding) return;
    setAdding(false);
    editor.addHotspot(xy(e.latlng));
  });
  const editIcon = (kind, label, title) => L.divIcon({ className: `pm-${kind} live-edit`, html: `<span style="--c:${kind === "dock" ? "#2ecc71" : "#ffb300"}" title="${title}">${label}</span>`, iconSize: [22, 22], iconAnchor: [11, 11] });
  const numField = (label, value, cls) => `<label>${label} <input type="number" step="any" class="${cls}" value="${value}" aria-label="${label}"></label>`;
  const legend = L.control({ position: "topright" });
  legend.onAdd = () => {
    const box = L.DomUtil.create("details", "map-legend small");
    L.DomEvent.disableClickPropagation(box);
    L.DomEvent.disableScrollPropagation(box);
    // Open on a wide screen; on a phone it would cover the map, so it starts closed (its summary stays).
    box.open = !window.matchMedia("(max-width: 700px)").matches;
    const row = (swatch, text) => `<div><span class="sw" style="${swatch}"></span>${text}</div>`;
    box.innerHTML = "<summary>legend</summary>" + display.modes.map((m) => row(`border:2px solid ${display.mode_colors[m]}`, modeLabel(m))).join("")
      + row("background:#2ecc71;border-radius:50%", "dock (charging disk)")
      + row("border:1px dashed #ffb300;border-radius:50%", "density hotspot (1 σ)")
      + row("border-top:2px dashed #c9d6e3;height:0", "planned route")
      + row("background:rgba(255,179,0,.35)", "clearance from land")
      + row("border:2px dashed #ff7043", "one-way narrow (one direction at a time)")
      + row(`border:2px solid ${display.margin_colors.danger}`, "below the energy reserve")
      + `<label><input type="checkbox" class="lbl-toggle" ${labels ? "checked" : ""}> labels</label>`;
    box.querySelector(".lbl-toggle").addEventListener("change", (e) => {
      labels = e.target.checked;
      localStorage.setItem("rsv.labels", labels ? "on" : "off");
      applyLabels();
    });
    return box;
  };
  legend.addTo(map);
  const applyLabels = () => {
    for (const g of [groups.boats, groups.stations]) {
      g.eachLayer((l) => { if (l.getTooltip()) { if (labels) l.openTooltip(); else l.closeTooltip(); } });
    }
  };
  const clearanceWeight = () => {
    // A stroke 2 x clearance wide centred on the coast: its water half is the band boats keep out of.
    const z = map.getZoom();
    const c = map.getCenter();
    const a = map.project(c, z), b = map.project(L.latLng(c.lat, c.lng + 1), z);
    return Math.max(1, 2 * clearanceM * Math.abs(b.x - a.x));
  };
  const drawClearance = () => {
    groups.clearance.clearLayers();
    if (!clearanceM || !coast.length) return;
    const w = clearanceWeight();
    for (const ring of coast) groups.clearance.addLayer(L.polygon(ring.map(ll), { color: "#ffb300", opacity: 0.28, weight: w, fill: false, interactive: false }));
  };
  map.on("zoomend", drawClearance);
  let regionKey = "";
  let size = 1.5;
  const boats = new Map();
  const trails = new Map();
  let cellsKey = null;
  let stationsKey = "";
  let narrowsKey = "";

  function drawRegion(scenario) {
    const rings = regionRings(scenario && scenario.region);
    const key = JSON.stringify(rings);
    if (key === regionKey) return;
    regionKey = key;
    groups.region.clearLayers();
    if (!rings.length) return;
    const pts = rings[0];
    const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
    size = Math.max(0.5, Math.max(Math.max(...xs) - Math.min(...xs), Math.max(...ys) - Math.min(...ys)) / 45);
    groups.region.addLayer(L.polygon(rings.map((r) => r.map(ll)), {
      color: "#4aa3ff", weight: 2, fillColor: "#0b3a66", fillOpacity: 0.35, interactive: false,
    }));
    for (const hole of rings.slice(1)) {
      groups.region.addLayer(L.polygon(hole.map(ll), { color: "#8d6e4a", weight: 1.5, fillColor: "#5b4630", fillOpacity: 0.8, interactive: false }));
    }
    coast = rings;
    clearanceM = scenario.clearance_m ?? 0;
    drawClearance();
    m.fitRings(rings);
    m.setGeo(scenario.geo, rings).then(() => { m.fitRings(rings); drawClearance(); });
  }

  function update(frame, scenario) {
    lastFrame = frame;
    if (scenario) lastScenario = scenario;
    if (scenario) drawRegion(scenario);
    const index = new Map(frame.vehicles.map((v, i) => [v.id, i]));
    // Cells (they change at the CVT rate: redrawn only when they changed).
    const cells = frame.cells || [];
    if (cells !== cellsKey) {
      cellsKey = cells;
      groups.cells.clearLayers();
      for (const c of cells) {
        const color = vehicleColor(index.get(c.id) ?? 0);
        for (const ring of c.rings || []) {
          if (ring.length >= 3) groups.cells.addLayer(L.polygon(ring.map(ll), { color, weight: 1, opacity: 0.5, fillColor: color, fillOpacity: 0.10, interactive: false }));
        }
      }
    }
    const stations = frame.stations || (scenario && scenario.stations) || [];
    const skey = JSON.stringify(stations);
    if (skey !== stationsKey) {
      stationsKey = skey;
      groups.stations.clearLayers();
      for (const s of stations) {
        const p = s.position;
        const disk = L.circle(ll(p), { radius: Math.max(s.radius_m || 1, 0.2), color: "#2ecc71", weight: 2, fillOpacity: 0.15, interactive: !editor })
          .bindTooltip(`dock ${s.id}${s.capacity ? ` (${s.capacity})` : ""}`, { direction: "top", permanent: true, className: "map-label" });
        groups.stations.addLayer(disk);
        if (!editor) continue;
        const mk = L.marker(ll(p), { draggable: true, keyboard: true, title: `dock ${s.id}`, icon: editIcon("dock", "⚓", `dock ${s.id}`), autoPan: true });
        mk.on("drag", () => disk.setLatLng(mk.getLatLng()));
        mk.on("dragend", () => editor && editor.moveDock(s.id, xy(mk.getLatLng())));
        const pop = L.DomUtil.create("div", "edit-pop");
        pop.innerHTML = `<b>dock ${s.id}</b>${numField("x (m)", p[0], "x")}${numField("y (m)", p[1], "y")}${numField("radius (m)", s.radius_m ?? 1, "r")}`
          + '<div class="pop-buttons"><button type="button" class="btn btn-small apply">Move dock</button></div>';
        pop.querySelector(".apply").addEventListener("click", () => {
          const v = (c) => { const raw = pop.querySelector(c).value; return raw === "" || Number.isNaN(Number(raw)) ? raw : Number(raw); };
          map.closePopup();
          editor && editor.moveDock(s.id, [v(".x"), v(".y")], v(".r"));
        });
        mk.bindPopup(pop, { minWidth: 180 });
        groups.stations.addLayer(mk);
      }
    }
    // Density hotspots (centre and 1-sigma ellipse), when the density changed.
    const density = frame.density || (scenario && scenario.density) || null;
    const dkey = JSON.stringify(density);
    if (dkey !== densityKey) {
      densityKey = dkey;
      groups.density.clearLayers();
      ((density && density.components) || []).forEach((g, k) => {
        const pts = [];
        for (let k = 0; k < 48; k++) { const a = (2 * Math.PI * k) / 48; pts.push(ll([g.mean[0] + g.sigma[0] * Math.cos(a), g.mean[1] + g.sigma[1] * Math.sin(a)])); }
        groups.density.addLayer(L.polygon(pts, { color: "#ffb300", weight: 1, dashArray: "3 3", fillColor: "#ffb300", fillOpacity: 0.06 + 0.1 * Math.min(1, g.weight ?? 1), interactive: false }));
        const tip = `hotspot #${k} · weight ${fmt1(g.weight ?? 1)} · σ ${fmt1(g.sigma[0])} × ${fmt1(g.sigma[1])} m`;
        if (!editor) {
          groups.density.addLayer(L.circleMarker(ll(g.mean), { radius: 4, color: "#ffb300", weight: 2, fillOpacity: 0.9 }).bindTooltip(tip, { direction: "top" }));
          return;
        }
        const mk = L.marker(ll(g.mean), { draggable: true, keyboard: true, title: `hotspot #${k}`, icon: editIcon("hot", "✦", `hotspot #${k}`), autoPan: true });
        mk.bindTooltip(tip, { direction: "top" });
        mk.on("dragend", () => editor && editor.moveHotspot(k, xy(mk.getLatLng())));
        mk.on("contextmenu", () => editor && editor.removeHotspot(k));
        const pop = L.DomUtil.create("div", "edit-pop");
        pop.innerHTML = `<b>hotspot #${k}</b>${numField("weight", g.weight ?? 1, "w")}${numField("σx (m)", g.sigma[0], "sx")}${numField("σy (m)", g.sigma[1], "sy")}`
          + '<div class="pop-buttons"><button type="button" class="btn btn-small apply">Apply</button><button type="button" class="btn btn-small btn-danger remove">Remove hotspot</button></div>';
        pop.querySelector(".apply").addEventListener("click", () => {
          const v = (c) => { const raw = pop.querySelector(c).value; return raw === "" || Number.isNaN(Number(raw)) ? raw : Number(raw); };
          map.closePopup();
          editor && editor.setHotspot(k, { mean: g.mean, sigma: [v(".sx"), v(".sy")], weight: v(".w") });
        });
        pop.querySelector(".remove").addEventListener("click", () => { map.closePopup(); editor && editor.removeHotspot(k); });
        mk.bindPopup(pop, { minWidth: 180 });
        groups.density.addLayer(mk);
      });
    }
    // One-way narrows (world/traffic.py): outline, and who holds each now.
    const narrows = frame.narrows || [];
    const nkey = JSON.stringify(narrows);
    if (nkey !== narrowsKey) {
      narrowsKey = nkey;
      groups.narrows.clearLayers();
      for (const nr of narrows) {
        if (!nr.outline || nr.outline.length < 3) continue;
        const held = nr.holders && nr.holders.length ? `held by ${nr.holders.join(", ")}` : "free";
        groups.narrows.addLayer(L.polygon(nr.outline.map(ll), { color: "#ff7043", weight: 2, dashArray: "6 4", fillOpacity: 0.08, className: "narrow" })
          .bindTooltip(`one-way ${nr.id} · ${held}`, { sticky: true }));
      }
    }
    // Cell centroids (the CVT's targets), with the cells.
    const cents = frame.centroids || [];
    if (cents !== centroidsKey) {
      centroidsKey = cents;
      groups.centroids.clearLayers();
      for (const c of cents) {
        if (!c.p) continue;
        const color = vehicleColor(index.get(c.id) ?? 0);
        groups.centroids.addLayer(L.circleMarker(ll(c.p), { radius: 3, color, weight: 1.5, fill: false, interactive: false, className: "centroid" }));
      }
    }
    frame.vehicles.forEach((v, i) => {
      if (v.x === null || v.y === null) return;
      // The planned route round the coast (when it bends), dashed in the boat's colour.
      let r = routes.get(v.id);
      if (v.path && v.path.length > 1) {
        if (!r) { r = L.polyline([], { color: vehicleColor(i), weight: 1.5, dashArray: "5 4", opacity: 0.85, interactive: false, className: "route" }); groups.routes.addLayer(r); routes.set(v.id, r); }
        r.setLatLngs(v.path.map(ll));
      } else if (r) { groups.routes.removeLayer(r); routes.delete(v.id); }
      const color = vehicleColor(i);
      const shape = boatShape(v.x, v.y, v.psi_b ?? v.psi ?? 0, size);
      let b = boats.get(v.id);
      const alert = marginLevel(v.h_en);
      const style = { color: alert === "danger" ? display.margin_colors.danger : display.mode_colors[v.mode] || "#fff", weight: alert ? 3 : 1.5, fillColor: color, fillOpacity: 0.95 };
      const waiting = v.wait && v.wait.narrow ? ` · ${v.wait.yielding ? "yielding" : "waiting for"} ${v.wait.narrow}` : "";
      const tip = `${v.id}${v.queued ? " · queued" : ""}${waiting} · ${modeLabel(v.mode)} · h_en ${fmt1(v.h_en)} mV`;
      if (v.queued) style.dashArray = "3 2";
      if (!b) {
        b = L.polygon(shape, style).bindTooltip(tip, { direction: "top", permanent: true, className: "map-label" });
        b.getElement?.();
        groups.boats.addLayer(b);
        boats.set(v.id, b);
      } else {
        b.setLatLngs(shape);
        b.setStyle(style);
        b.setTooltipContent(tip);
      }
      const trail = frame.trails && frame.trails[v.id];
      if (trail) {
        let t = trails.get(v.id);
        if (!t) { t = L.polyline([], { color, weight: 1.5, opacity: 0.7, interactive: false }); groups.trails.addLayer(t); trails.set(v.id, t); }
        t.setLatLngs(trail.filter((q) => q && q[0] !== null && q[1] !== null).map(ll));
      }
    });
    for (const [id, b] of boats) if (!index.has(id)) { groups.boats.removeLayer(b); boats.delete(id); }
    if (!labels) applyLabels();
  }

  function clear() {
    for (const g of Object.values(groups)) g.clearLayers();
    boats.clear(); trails.clear(); routes.clear(); regionKey = ""; cellsKey = null; stationsKey = ""; narrowsKey = ""; densityKey = ""; centroidsKey = null;
  }
  /** Redraw the hotspots and docks as they are (after a refused edit: the dragged marker goes back). */
  function resetEdits() {
    densityKey = ""; stationsKey = "";
    if (lastFrame) update(lastFrame, lastScenario);
  }

  /** Let the map edit a live run (`ed`: {addHotspot(p), moveHotspot(k, p), setHotspot(k, g), removeHotspot(k),
   * moveDock(id, p, r?)}), or stop (null). */
  function setEditor(ed) {
    if (!!ed === !!editor) { editor = ed; return; }
    editor = ed;
    if (editBar) editBar.querySelector(".add-hot").disabled = !ed;
    setAdding(false);
    resetEdits();
  }

  /** What became of an edit, shown on the map: {ok, text} (text may be a DOM node). */
  function showEditResult(ok, body) {
    const box = editBar && editBar.querySelector(".edit-result");
    if (!box) return;
    box.className = `edit-result ${ok ? "ok" : "err"}`;
    box.replaceChildren(body);
    box.hidden = false;
    clearTimeout(showEditResult.timer);
    showEditResult.timer = setTimeout(() => { box.hidden = true; }, ok ? 5000 : 12000);
  }

  return { update, clear, setEditor, resetEdits, showEditResult, get editing() { return !!editor; }, get size() { return size; } };
}

const fmt0 = (x) => (Number.isFinite(x) ? x.toFixed(0) : "—");
const fmt1 = (x) => (Number.isFinite(x) ? x.toFixed(1) : "—");
