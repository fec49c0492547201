// The charts of the selected run (battery E, margin h_en, coverage cost H): uPlot, live from the history
// the stream records or from the log under review; a click seeks there.

/* global uPlot */
import { $ } from "./common.js";
import { vehicleColor } from "./map2d.js";
import { state, display, runParams } from "./state.js";
import { seek } from "./review.js";
export function destroyPlots() {
  for (const k of Object.keys(state.plots)) {
    if (state.plots[k]) state.plots[k].destroy();
    state.plots[k] = null;
  }
}

const axisStyle = { stroke: "#8ea4bd", grid: { stroke: "rgba(142,164,189,.12)", width: 1 }, ticks: { stroke: "rgba(142,164,189,.25)", width: 1 } };

/** Times to mark on every chart: applied edits and the operator's pause/resume. */
function marks() {
  const out = state.edits.map((r) => ({ t: r.t_s, label: "edit", color: "#b39ddb" }));
  for (const e of state.events.values()) if (e.kind === "control") out.push({ t: e.t_s, label: e.action, color: "#90a4ae" });
  return out;
}

/** A uPlot plugin: horizontal reference lines [{y, color, label}], marks of edits and pauses, the review cursor. */
function guides(lines) {
  return {
    hooks: {
      draw: [(u) => {
        const ctx = u.ctx;
        ctx.save();
        ctx.lineWidth = 1.5 * devicePixelRatio;
        ctx.font = `${11 * devicePixelRatio}px sans-serif`;
        for (const g of lines()) {
          const y = u.valToPos(g.y, "y", true);
          if (!Number.isFinite(y) || y < u.bbox.top || y > u.bbox.top + u.bbox.height) continue;
          ctx.strokeStyle = g.color;
          ctx.fillStyle = g.color;
          ctx.setLineDash([6 * devicePixelRatio, 4 * devicePixelRatio]);
          ctx.beginPath(); ctx.moveTo(u.bbox.left, y); ctx.lineTo(u.bbox.left + u.bbox.width, y); ctx.stroke();
          ctx.textAlign = "right"; // at the right end: the left one was cut by the axis ("ning 60 mV")
          ctx.fillText(g.label, u.bbox.left + u.bbox.width - 4 * devicePixelRatio, y - 3 * devicePixelRatio);
        }
        // Edits and the operator's pause/resume, as dotted vertical marks (also listed in the events).
        ctx.setLineDash([2 * devicePixelRatio, 3 * devicePixelRatio]);
        ctx.textAlign = "left";
        for (const mk of marks()) {
          const x = u.valToPos(mk.t, "x", true);
          if (!Number.isFinite(x) || x < u.bbox.left || x > u.bbox.left + u.bbox.width) continue;
          ctx.strokeStyle = mk.color;
          ctx.fillStyle = mk.color;
          ctx.beginPath(); ctx.moveTo(x, u.bbox.top); ctx.lineTo(x, u.bbox.top + u.bbox.height); ctx.stroke();
          ctx.fillText(mk.label, x + 3 * devicePixelRatio, u.bbox.top + 11 * devicePixelRatio);
        }
        if (state.rv.mode === "review") {
          const x = u.valToPos(state.rv.t, "x", true);
          ctx.setLineDash([]);
          ctx.strokeStyle = "#7fe3ee";
          ctx.beginPath(); ctx.moveTo(x, u.bbox.top); ctx.lineTo(x, u.bbox.top + u.bbox.height); ctx.stroke();
        }
        ctx.restore();
      }],
    },
  };
}

function hPct(h) {
  return h.H.map((v) => (v === null || !state.H0 ? null : (100 * v) / state.H0));
}

function makePlots() {
  const h = state.hist;
  const width = (sel) => $(sel).clientWidth || 420;
  const tAxis = { ...axisStyle, label: "t (s)", labelSize: 18, size: 36 };
  const seriesOf = () => [{ label: "t (s)" }, ...h.ids.map((id, i) => ({ label: id, stroke: vehicleColor(i), width: 1.4, points: { show: false } }))];
  const clickSeek = (u) => { u.over.addEventListener("click", () => { const t = u.posToVal(u.cursor.left, "x"); if (Number.isFinite(t)) seek(t); }); };
  const bp = () => runParams();
  state.plots.battery = new uPlot({
    width: width("#chart-battery"), height: 220, legend: { show: h.n <= 12, live: true }, scales: { x: { time: false } },
    axes: [tAxis, { ...axisStyle, size: 52 }], series: seriesOf(),
    plugins: [guides(() => [{ y: bp().eMin + bp().reserve, color: display.margin_colors.warn, label: "E_min + reserve" }, { y: bp().eMin, color: display.margin_colors.danger, label: "E_min" }])],
    hooks: { ready: [clickSeek] },
  }, [h.t, ...h.E], $("#chart-battery"));
  state.plots.margin = new uPlot({
    width: width("#chart-margin"), height: 220, legend: { show: h.n <= 12, live: true }, scales: { x: { time: false } },
    axes: [tAxis, { ...axisStyle, size: 52 }], series: seriesOf(),
    plugins: [guides(() => [{ y: display.margin_warn_mv, color: display.margin_colors.warn, label: `warning ${display.margin_warn_mv} mV` }, { y: display.margin_danger_mv, color: display.margin_colors.danger, label: `reserve (h_en = ${display.margin_danger_mv})` }])],
    hooks: { ready: [clickSeek] },
  }, [h.t, ...h.h_en], $("#chart-margin"));
  state.plots.cost = new uPlot({
    width: width("#chart-cost"), height: 220, legend: { show: true, live: true }, scales: { x: { time: false } },
    axes: [tAxis, { ...axisStyle, size: 52, values: (u, vals) => vals.map((v) => (v === null ? "" : `${+v.toPrecision(4)} %`)) }],
    series: [{ label: "t (s)" }, { label: "H (%)", stroke: "#26c6da", width: 2, fill: "rgba(38,198,218,.10)", points: { show: false } }],
    plugins: [guides(() => [])],
    hooks: { ready: [clickSeek] },
  }, [h.t, hPct(h)], $("#chart-cost"));
}

export function renderPlots() {
  const h = state.hist;
  if (!h || h.t.length < 1 || typeof uPlot === "undefined") return;
  if (!state.plots.battery) { makePlots(); return; }
  state.plots.battery.setData([h.t, ...h.E]);
  state.plots.margin.setData([h.t, ...h.h_en]);
  state.plots.cost.setData([h.t, hPct(h)]);
}

export function redrawCursor() {
  for (const p of Object.values(state.plots)) if (p) p.redraw(false, false);
}

export const resizer = new ResizeObserver(() => {
  const pairs = [["battery", "#chart-battery"], ["margin", "#chart-margin"], ["cost", "#chart-cost"]];
  for (const [k, sel] of pairs) {
    const p = state.plots[k];
    const w = $(sel).clientWidth;
    if (p && w && Math.abs(p.width - w) > 2) p.setSize({ width: w, height: 220 });
  }
});
