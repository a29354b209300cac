// Formatting and small DOM helpers. Text from the server is only ever set as textContent.

export const $ = (id) => document.getElementById(id);

export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children) if (c !== null && c !== undefined) e.append(c);
  return e;
}

export const isNum = (x) => typeof x === "number" && Number.isFinite(x);
export const fixed = (x, digits) => (isNum(x) ? x.toFixed(digits) : "n/a");
export const us = (t, digits = 1) => (isNum(t) ? `${(t * 1e6).toFixed(digits)} µs` : "never");
export const ms = (v) => `${fixed(v, 2)} m/s`;
// an axis title from a served time series: the engine's label of column k and its unit, or the
// unit it is drawn in (GET /jobs/{id}/velocity and /live give labels and units, engine.columns)
export const axis = (h, k, unit) => `${h.labels[k]} (${unit || h.units[k]})`;

// a number as a person would type it: up to 6 significant digits, no trailing zeros
export function short(x) {
  if (!isNum(x)) return String(x);
  return String(Number(x.toPrecision(6)));
}

export function duration(s) {
  if (!isNum(s) || s < 0) return "";
  if (s < 90) return `${Math.max(1, Math.round(s))} s`;
  if (s < 5400) return `${Math.round(s / 60)} min`;
  return `${(s / 3600).toFixed(1)} h`;
}

// units as the engine names them ("kg/m^3") to units as people read them (kg/m³)
const UNIT_TEXT = { "-": "dimensionless", "kg/m^3": "kg/m³", "Pa m^0.5": "Pa·m^½", deg: "°", dx: "lattice spacings" };
export const unitText = (u) => UNIT_TEXT[u] || u;

// the unit a field is shown in where SI is not how people think of it (mm, µs, g); the API stays SI.
// scale: display value = SI value x scale
const SHOWN = { m: ["mm", 1e3], s: ["µs", 1e6], kg: ["g", 1e3] };
export function shownUnit(f) {
  if (f.path === "numerics.dt") return { unit: "ns", scale: 1e9 };  // a time step is ns, a run is µs
  const [unit, scale] = SHOWN[f.unit] || [f.unit, 1];
  return { unit, scale };
}
// a display value back to SI, without the binary noise of the division (1.5 mm -> 0.0015 m)
export const toSI = (x, scale) => (scale === 1 ? x : Number((x / scale).toPrecision(15)));
export const fromSI = (x, scale) => (scale === 1 ? x : Number((x * scale).toPrecision(15)));

// the seconds a running job still needs, from its own rate so far (server clocks only: no skew)
export function timeLeft(job) {
  if (job.status !== "running" || !job.started_at || !job.updated_at || !(job.progress > 0.01)) return null;
  const spent = (Date.parse(job.updated_at) - Date.parse(job.started_at)) / 1000;
  if (!(spent > 0)) return null;
  return (spent * (1 - job.progress)) / job.progress;
}

export const ACTIVE = new Set(["queued", "running"]);
