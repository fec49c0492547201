// The 2D map of the dashboard: Leaflet (vendored) in a metric CRS (L.CRS.Simple: 1 unit = 1 m, x east,
// y north), with a scale bar, a grid, cursor coordinates (and lon/lat when the scenario has a geographic
// origin), an optional basemap tile URL, and a fleet layer drawing frames (live or review).

/* global L */

export const ll = (p) => L.latLng(p[1], p[0]);
export const xy = (latlng) => [round2(latlng.lng), round2(latlng.lat)];
export const round2 = (v) => Math.round(v * 100) / 100;

const EARTH_RADIUS_M = 6371008.8;
const MODE_STROKE = { COVER: "#e5eef8", RETURN: "#ffb300", CHARGE: "#2ecc71", LEAVE: "#26c6da" };
const PALETTE = [
  [255, 112, 67], [41, 182, 246], [255, 213, 79], [171, 71, 188], [102, 187, 106], [236, 64, 122],
  [38, 198, 218], [255, 167, 38], [126, 87, 194], [212, 225, 87], [239, 83, 80], [77, 208, 225],
];

export function vehicleColor(i) {
  if (i < PALETTE.length) return `rgb(${PALETTE[i].join(",")})`;
  return `hsl(${(i * 137.508) % 360}, 65%, 60%)`;
}

/** The rings of a scenario's region: [exterior, ...holes] (a plain list of points has no holes). */
export function regionRings(region) {
  if (!region) return [];
  if (Array.isArray(region)) return [region];
  if (region.exterior) return [region.exterior, ...(region.holes || [])];
  return [];
}

/** lon/lat of local metres around a geographic origin: the azimuthal equidistant projection near its centre
 * (spherical Earth; [reading] within a few km it differs from pyproj's ellipsoidal one by well under 0.5 %). */
export function toLonLat(geo, x, y) {
  const lat0 = (geo.lat_deg * Math.PI) / 180;
  const lat = geo.lat_deg + (y / EARTH_RADIUS_M) * (180 / Math.PI);
  const lon = geo.lon_deg + (x / (EARTH_RADIUS_M * Math.cos(lat0))) * (180 / Math.PI);
  return [lon, lat];
}

function niceStep(span) {
  const raw = span / 8;
  const p = 10 ** Math.floor(Math.log10(raw));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

/** A metric Leaflet map in `container`: {map, setGeo, setBasemap, fitRings}. */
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

  // Cursor coordinates (m, and lon/lat when the scenario is geographic).
  let geo = null;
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
    if (geo) {
      const [lon, lat] = toLonLat(geo, x, y);
      text += ` · ${lat.toFixed(6)}°, ${lon.toFixed(6)}°`;
    }
    cursor.getContainer().textContent = text;
  });

  let basemap = null;
  const api = {
    map,
    setGeo(g) { geo = g || null; },
    /** An optional tile layer (off by default). Tiles must be in the map's metric frame, e.g. made by
     * gdal2tiles --profile=raster from an orthophoto of the area; a web-mercator URL would not line up. */
    setBasemap(url) {
      if (basemap) { map.removeLayer(basemap); basemap = null; }
      if (url) basemap = L.tileLayer(url, { noWrap: true, opacity: 0.75 }).addTo(map).bringToBack();
    },
    fitRings(rings) {
      const pts = rings.flat();
      if (!pts.length) return;
      map.fitBounds(L.latLngBounds(pts.map(ll)), { padding: [24, 24], animate: false });
      drawGrid();
    },
    redraw: drawGrid,
  };
  if (basemapUrl) api.setBasemap(basemapUrl);
  setTimeout(() => { map.invalidateSize(); drawGrid(); }, 0);
  return api;
}

function boatShape(x, y, psi, size) {
  const c = Math.cos(psi), s = Math.sin(psi);
  const pt = (u, v) => L.latLng(y + u * s + v * c, x + u * c - v * s);
  return [pt(size, 0), pt(-0.7 * size, 0.55 * size), pt(-0.4 * size, 0), pt(-0.7 * size, -0.55 * size)];
}

/** Draws frames ({vehicles, cells, stations, trails?}) on `m` (from createMap); update(frame, scenario). */
export function createFleetLayer(m) {
  const map = m.map;
  const groups = {
    region: L.layerGroup().addTo(map),
    cells: L.layerGroup().addTo(map),
    stations: L.layerGroup().addTo(map),
    trails: L.layerGroup().addTo(map),
    boats: L.layerGroup().addTo(map),
  };
  let regionKey = "";
  let size = 1.5;
  const boats = new Map();
  const trails = new Map();
  let cellsKey = null;
  let stationsKey = "";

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
    m.setGeo(scenario.geo);
    m.fitRings(rings);
  }

  function update(frame, scenario) {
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
        groups.stations.addLayer(L.circle(ll(p), { radius: Math.max(s.radius_m || 1, 0.2), color: "#2ecc71", weight: 2, fillOpacity: 0.15 })
          .bindTooltip(`dock ${s.id}`, { direction: "top" }));
      }
    }
    frame.vehicles.forEach((v, i) => {
      if (v.x === null || v.y === null) return;
      const color = vehicleColor(i);
      const shape = boatShape(v.x, v.y, v.psi_b ?? v.psi ?? 0, size);
      let b = boats.get(v.id);
      const alert = v.h_en < 0 ? "danger" : v.h_en < 60 ? "warn" : "";
      const style = { color: alert === "danger" ? "#e74c3c" : MODE_STROKE[v.mode] || "#fff", weight: alert ? 3 : 1.5, fillColor: color, fillOpacity: 0.95 };
      const tip = `${v.id} · ${v.mode} · E ${fmt0(v.E)} mV · h_en ${fmt1(v.h_en)} mV`;
      if (!b) {
        b = L.polygon(shape, style).bindTooltip(tip, { direction: "top" });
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
  }

  function clear() {
    for (const g of Object.values(groups)) g.clearLayers();
    boats.clear(); trails.clear(); regionKey = ""; cellsKey = null; stationsKey = "";
  }
  return { update, clear, get size() { return size; } };
}

const fmt0 = (x) => (Number.isFinite(x) ? x.toFixed(0) : "—");
const fmt1 = (x) => (Number.isFinite(x) ? x.toFixed(1) : "—");
