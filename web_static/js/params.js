// Live parameters of the selected run: gains and speed through PATCH /api/runs/{id}/params.

import { $, el, api, errorNode, toast } from "./common.js";
import { state } from "./state.js";
import { refreshRuns } from "./runs.js";
// Each gain's description, unit, range and default: the scenario's JSON schema (GET /api/scenarios/schema).
let schemaAsk = null;
let gainInfo = null; // "group.name" -> {description, unit, min, max, default}

function refOf(node) {
  if (!node) return null;
  if (node.$ref) return node.$ref.split("/").pop();
  const inner = (node.allOf || node.anyOf || []).find((n) => n.$ref);
  return inner ? inner.$ref.split("/").pop() : null;
}

async function loadGainInfo() {
  if (!schemaAsk) schemaAsk = api("/api/scenarios/schema").catch(() => null);
  const schema = await schemaAsk;
  if (!schema || gainInfo) return;
  const defs = schema.$defs || {};
  const gains = defs[refOf(schema.properties && schema.properties.gains)] || defs.Gains;
  gainInfo = {};
  for (const [group, node] of Object.entries((gains && gains.properties) || {})) {
    const def = defs[refOf(node)];
    for (const [name, p] of Object.entries((def && def.properties) || {})) {
      gainInfo[`${group}.${name}`] = {
        description: p.description || "", unit: p.unit || "", default: p.default,
        min: p.minimum ?? p.exclusiveMinimum, max: p.maximum ?? p.exclusiveMaximum,
        open: [p.exclusiveMinimum !== undefined, p.exclusiveMaximum !== undefined],
      };
    }
  }
  fillGains();
}

const unitText = (u) => (u && u !== "—" ? u : "");

export function fillGains() {
  if (!gainInfo) loadGainInfo();
  // The run's own scenario (defaults filled by the server), never a preset's: an uploaded scenario without
  // `gains` still lists every gain with its value.
  const s = state.runScenario.get(state.selected);
  const sel = $("#gain-name");
  const previous = sel.value;
  const options = [];
  if (s && s.gains) {
    for (const [group, values] of Object.entries(s.gains)) {
      for (const [name, value] of Object.entries(values)) options.push({ path: `${group}.${name}`, value });
    }
  }
  sel.replaceChildren(...options.map((o) => {
    const unit = gainInfo && unitText((gainInfo[o.path] || {}).unit);
    return el("option", { value: o.path, "data-value": String(o.value), text: unit ? `${o.path} (${unit})` : o.path });
  }));
  if (options.some((o) => o.path === previous)) sel.value = previous;
  else if (options.some((o) => o.path === "guidance.k_q_m_per_s")) sel.value = "guidance.k_q_m_per_s";
  showGainValue();
}

export function showGainValue() {
  const opt = $("#gain-name").selectedOptions[0];
  if (opt) $("#gain-value").value = opt.dataset.value;
  const info = opt && gainInfo ? gainInfo[opt.value] : null;
  const hint = $("#gain-hint");
  const unit = info ? unitText(info.unit) : "";
  $("#gain-unit").textContent = unit;
  if (!info) { hint.textContent = ""; return; }
  const lo = info.min === undefined ? "(−∞" : `${info.open[0] ? "(" : "["}${info.min}`;
  const hi = info.max === undefined ? "∞)" : `${info.max}${info.open[1] ? ")" : "]"}`;
  hint.textContent = `${info.description}${info.description ? " · " : ""}${unit ? `in ${unit} · ` : info.unit === "—" ? "no single unit (a fixed-time gain) · " : ""}range ${lo}, ${hi} · default ${info.default ?? "—"}`;
}

async function patchParams(body, what) {
  const box = $("#gain-result");
  box.hidden = true;
  $("#gain-value").classList.remove("invalid");
  $("#run-speed").classList.remove("invalid");
  const id = state.selected;
  try {
    const res = await api(`/api/runs/${id}/params`, { method: "PATCH", body });
    if (res && res.scenario) {
      state.runScenario.set(id, res.scenario);
      fillGains();
    }
    box.className = "form-result ok";
    box.replaceChildren(el("b", { text: "Accepted: " }), el("code", { text: what }), document.createTextNode(" (applied at the next step, echoed below)"));
    box.hidden = false;
    toast("Edit accepted", what, "ok");
  } catch (err) {
    box.className = "form-result err";
    box.replaceChildren(errorNode(err, "Edit refused: "));
    box.hidden = false;
    return err;
  }
  return null;
}

export async function submitGain(ev) {
  ev.preventDefault();
  const path = $("#gain-name").value;
  const raw = $("#gain-value").value;
  const value = Number(raw);
  if (!path) return;
  const [group, name] = path.split(".");
  // Send what was typed (an empty or non-numeric value reaches the server and is named in its 422).
  const body = { gains: { [group]: { [name]: raw === "" || Number.isNaN(value) ? raw : value } } };
  const err = await patchParams(body, `gains.${path} = ${raw}`);
  if (err) $("#gain-value").classList.add("invalid");
}

export async function submitSpeed(ev) {
  ev.preventDefault();
  const raw = $("#run-speed").value;
  const err = await patchParams({ speed: raw === "" ? raw : Number(raw) }, `speed = ${raw}`);
  if (err) $("#run-speed").classList.add("invalid");
  else refreshRuns();
}
