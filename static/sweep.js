// Sweeps (issue 18): every nose at every speed, one member job per run (POST /sweeps). The form, the
// list of sweeps (GET /sweeps), one sweep's view (GET /sweeps/{id}, polled while it runs: its curve,
// V50 band, Recht-Ipson fit and probability of perforation drawn by curvePlot, a table of its points
// linking each to its member jobs, its CSV and figures) and two sweeps compared on one plot.
// Every number shown is the server's; the units are the sweep's own (its `units`).
import { Problem, getJSON, problemText, write } from "./api.js";
import { $, ACTIVE, el, fixed, isNum, short } from "./fmt.js";
import { ticks } from "./plot.js";

const NS = "http://www.w3.org/2000/svg";
const POLL_MS = 1000;          // a running sweep is read again once a second...
const POLL_MAX = 4 * 3600;     // ...for at most about four hours of this tab's time: then Refresh
const PAGE_PRESET = "tiny";
let NOSES = [];                // the engine's nose names, in its order (GET /scene-fields): a nose keeps its colour
let shown = null;              // the id of the sweep on show
let timer = null, polls = 0;
const picked = new Set();      // sweeps picked in the list for a comparison
let ready = null;
let listTimer = null;          // the list is read again every few seconds while a sweep in it runs and it is on show

function svgEl(tag, attrs = {}, text) {
  const e = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

const colourOf = (nose) => { const k = NOSES.indexOf(nose); return k < 0 ? 7 : k; };
// an interval [low, high]; a null bound is a side the shots leave open
function interval(iv, digits = 2) {
  const [lo, hi] = iv || [];
  if (isNum(lo) && isNum(hi)) return `${fixed(lo, digits)} to ${fixed(hi, digits)}`;
  if (isNum(hi)) return `up to ${fixed(hi, digits)}`;
  if (isNum(lo)) return `from ${fixed(lo, digits)}`;
  return "none";
}
const speedUnit = (doc) => (doc.units && doc.units.speed) || "m/s";

/** The Recht-Ipson residual velocity, v_r = a (v^p - v_bl^p)^(1/p) for v > v_bl, else 0
 *  (R. F. Recht and T. W. Ipson, "Ballistic perforation dynamics", J. Appl. Mech. 30 (1963) 384-390). */
export function rechtIpson(v, { a, p, v_bl: vbl }) {
  return v > vbl ? a * (v ** p - vbl ** p) ** (1 / p) : 0;
}

// erf, to 1.5e-7 (Abramowitz and Stegun 7.1.26): enough to draw the fitted law of perforation
function erf(x) {
  const t = 1 / (1 + 0.3275911 * Math.abs(x));
  const y = 1 - ((((1.061405429 * t - 1.453152027) * t + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t * Math.exp(-x * x);
  return x < 0 ? -y : y;
}

/** The fitted probability of perforation at v (ballistic_limit: v50, spread, fit probit or logistic), as the figure draws it. */
export function perforationLaw(v, { v50, spread, fit }) {
  const z = (v - v50) / spread;
  return fit === "logistic" ? 1 / (1 + Math.exp(-z)) : 0.5 * (1 + erf(z / Math.SQRT2));
}

/**
 * curvePlot(box, {sets, unit, label}): the ballistic curve. sets: [{name, hollow, noses: [the sweep's
 * noses.{nose} objects]}]; per nose its points (v_r against v_i, with ± u as error bars), the
 * Recht-Ipson fit where it was fitted, V50 as a dashed line in its band (the interval), and below on
 * an axis of its own the probability of perforation with its interval. Point markers are circle.pt.
 */
export function curvePlot(box, { sets, unit, label }) {
  const holder = el("div", { class: "svg-holder" });
  const legend = el("ul", { class: "legend" });
  box.replaceChildren(holder, legend);
  const all = sets.flatMap((s) => s.noses.map((n) => ({ set: s, n })));
  const pts = all.flatMap(({ n }) => n.curve);
  if (!pts.length) { holder.textContent = "No point has ended yet."; }
  for (const { set, n } of all) {
    const c = colourOf(n.nose);
    legend.append(el("li", {}, el("span", { class: `sw s${c}${set.hollow ? " hollow-sw" : ""}` }),
                     `${set.name ? `${set.name}: ` : ""}${n.nose}`));
  }
  legend.append(el("li", {}, el("span", { class: "sw marker-sw" }), "V50, its 95 % interval as a band (and a bar above the plot); below, dotted: the fitted law of perforation"));
  if (!pts.length) return;
  const bl = (n) => n.ballistic_limit || {};
  const xsAll = pts.map((p) => p.impact_velocity)
    .concat(all.flatMap(({ n }) => (isNum(bl(n).v50) ? [bl(n).v50] : [])));
  const xt = ticks(Math.min(...xsAll), Math.max(...xsAll), 6);
  const [x0, x1] = [xt[0], xt[xt.length - 1]];
  const fits = all.filter(({ n }) => n.recht_ipson && n.recht_ipson.fitted);
  const fitTop = fits.map(({ n }) => rechtIpson(x1, n.recht_ipson));
  const ys = pts.map((p) => (p.residual_velocity || 0) + (p.residual_velocity_uncertainty || 0)).concat(fitTop, [0]);
  const yt = ticks(0, Math.max(...ys), 5);
  const y1 = yt[yt.length - 1];
  // above the upper panel a strip with each nose's V50 interval as a bar, clear of the points
  const barred = all.filter(({ n }) => isNum(bl(n).v50));
  const M = { left: 62, right: 14, top: 14 + 8 * barred.length, gap: 46, bottom: 42 };
  const width = Math.max(300, holder.clientWidth || 700);
  const hMain = Math.round(Math.min(340, Math.max(200, width * 0.42))), hP = 110;
  const height = M.top + hMain + M.gap + hP + M.bottom;
  const pw = width - M.left - M.right;
  const px = (x) => M.left + ((x - x0) / (x1 - x0)) * pw;
  const py = (y) => M.top + (1 - y / y1) * hMain;
  const pTop = M.top + hMain + M.gap;
  const pp = (q) => pTop + (1 - q) * hP;
  const svg = svgEl("svg", { width, height, viewBox: `0 0 ${width} ${height}`, role: "img", "aria-label": label, class: "chart curve" });
  const clamp = (x) => Math.min(x1, Math.max(x0, x));
  // the V50 bands first, under everything, in both panels (a side the shots leave open reaches the axis'
  // end, as in the figure); on top of the upper panel each nose's interval again as a bar, so that
  // bands over one another can be told apart
  barred.forEach(({ set, n }, k) => {
    const b = bl(n), c = colourOf(n.nose);
    const [lo, hi] = [0, 1].map((j) => (isNum((b.interval || [])[j]) ? clamp(b.interval[j]) : j ? x1 : x0));
    const yb = 8 + 8 * k;
    const bar = svgEl("path", { class: `v50-bar s${c}${set.hollow ? " second" : ""}`, "data-nose": n.nose,
                                d: `M${px(lo)},${yb - 3}V${yb + 3}M${px(lo)},${yb}H${px(hi)}M${px(hi)},${yb - 3}V${yb + 3}` });
    bar.append(svgEl("title", {}, `${set.name ? `${set.name}, ` : ""}${n.nose}: V50 ${short(b.v50)} ${unit}, interval `
                                  + `${interval(b.interval, 1)} (${b.method})`));
    for (const [top, h] of [[M.top, hMain], [pTop, hP]]) {
      svg.append(svgEl("rect", { class: `v50-band fill-s${c}`, x: px(lo), y: top, width: Math.max(1, px(hi) - px(lo)), height: h,
                                 "data-nose": n.nose }));
      const v = svgEl("line", { class: `v50 s${c}${set.hollow ? " second" : ""}`, x1: px(b.v50), x2: px(b.v50), y1: top, y2: top + h,
                                "data-nose": n.nose });
      v.append(svgEl("title", {}, `${set.name ? `${set.name}, ` : ""}${n.nose}: V50 ${short(b.v50)} ${unit}`));
      svg.append(v);
    }
    svg.append(bar);
    // the fitted law of perforation, dotted, where the fit gave a spread
    if (isNum(b.spread) && b.spread > 0) {
      const d = [];
      for (let i = 0; i <= 120; i++) { const v = x0 + ((x1 - x0) * i) / 120; d.push(`${i ? "L" : "M"}${px(v).toFixed(1)},${pp(perforationLaw(v, b)).toFixed(1)}`); }
      svg.append(svgEl("path", { class: `pfit s${c}`, d: d.join(""), "data-nose": n.nose }));
    }
  });
  // axes and grids
  for (const t of yt) {
    svg.append(svgEl("line", { class: "grid", x1: M.left, x2: M.left + pw, y1: py(t), y2: py(t) }));
    svg.append(svgEl("text", { class: "tick", x: M.left - 6, y: py(t) + 4, "text-anchor": "end" }, short(t)));
  }
  for (const q of [0, 0.5, 1]) {
    svg.append(svgEl("line", { class: "grid", x1: M.left, x2: M.left + pw, y1: pp(q), y2: pp(q) }));
    svg.append(svgEl("text", { class: "tick", x: M.left - 6, y: pp(q) + 4, "text-anchor": "end" }, short(q)));
  }
  const every = pw / xt.length < 44 ? 2 : 1;
  xt.forEach((t, j) => {
    for (const [top, h] of [[M.top, hMain], [pTop, hP]]) svg.append(svgEl("line", { class: "grid", x1: px(t), x2: px(t), y1: top, y2: top + h }));
    if (j % every === 0) {
      svg.append(svgEl("text", { class: "tick", x: px(t), y: M.top + hMain + 16, "text-anchor": "middle" }, short(t)));
      svg.append(svgEl("text", { class: "tick", x: px(t), y: pTop + hP + 16, "text-anchor": "middle" }, short(t)));
    }
  });
  svg.append(svgEl("text", { class: "axis-label", x: M.left + pw / 2, y: height - 6, "text-anchor": "middle" }, `impact velocity (${unit})`));
  svg.append(svgEl("text", { class: "axis-label", x: 0, y: 0, "text-anchor": "middle",
                             transform: `translate(14 ${M.top + hMain / 2}) rotate(-90)` }, `residual velocity (${unit})`));
  svg.append(svgEl("text", { class: "axis-label", x: 0, y: 0, "text-anchor": "middle",
                             transform: `translate(14 ${pTop + hP / 2}) rotate(-90)` }, "P(perforation)"));
  // the fits: sampled from v_bl to the axis' end
  for (const { set, n } of fits) {
    const r = n.recht_ipson, c = colourOf(n.nose), from = Math.max(x0, r.v_bl);
    if (!(from < x1)) continue;
    const d = [];
    for (let i = 0; i <= 80; i++) { const v = from + ((x1 - from) * i) / 80; d.push(`${i ? "L" : "M"}${px(v).toFixed(1)},${py(rechtIpson(v, r)).toFixed(1)}`); }
    const path = svgEl("path", { class: `fit s${c}${set.hollow ? " second" : ""}`, d: d.join(""), "data-nose": n.nose });
    path.append(svgEl("title", {}, `${n.nose} Recht-Ipson fit: a ${short(r.a)}, p ${short(r.p)}, v_bl ${short(r.v_bl)} ${unit}`));
    svg.append(path);
  }
  // the points, with error bars: v_r ± u above, P with its interval below
  all.forEach(({ set, n }, k) => {
    const c = colourOf(n.nose), cls = set.hollow ? `pt hollow s${c}` : `dot pt s${c}`;
    const dx = (k - (all.length - 1) / 2) * 4;  // the noses' P markers side by side where they coincide
    for (const p of n.curve) {
      const x = px(p.impact_velocity), xq = x + dx, vr = p.residual_velocity, u = p.residual_velocity_uncertainty;
      if (isNum(vr) && isNum(u) && u > 0) {
        svg.append(svgEl("path", { class: `errbar s${c}`, d: `M${x - 4},${py(vr - u)}H${x + 4}M${x},${py(vr - u)}V${py(vr + u)}M${x - 4},${py(vr + u)}H${x + 4}` }));
      }
      const dot = svgEl("circle", { class: cls + (p.decided ? "" : " undecided"), cx: x, cy: py(isNum(vr) ? vr : 0), r: 5,
                                    "data-nose": n.nose, "data-v": p.impact_velocity });
      dot.append(svgEl("title", {}, `${set.name ? `${set.name}, ` : ""}${n.nose} at ${short(p.impact_velocity)} ${unit}: `
                                    + `${p.decided ? p.outcome : "UNDECIDED"}, v_r ${fixed(vr, 2)}${isNum(u) ? ` ± ${fixed(u, 2)}` : ""} ${unit}`));
      svg.append(dot);
      const [lo, hi] = p.perforation_interval || [];
      if (isNum(lo) && isNum(hi)) svg.append(svgEl("line", { class: `errbar pbar s${c}`, x1: xq, x2: xq, y1: pp(lo), y2: pp(hi) }));
      const q = svgEl("circle", { class: `${set.hollow ? "hollow" : "dot"} ppt s${c}`, cx: xq, cy: pp(p.perforation_probability), r: 4,
                                  "data-nose": n.nose, "data-v": p.impact_velocity });
      q.append(svgEl("title", {}, `${n.nose} at ${short(p.impact_velocity)} ${unit}: P ${fixed(p.perforation_probability, 2)} `
                                  + `(${isNum(lo) ? `${fixed(lo, 2)} to ${fixed(hi, 2)}` : "no interval"})`));
      svg.append(q);
    }
  });
  holder.replaceChildren(svg);
}

// --- the form -------------------------------------------------------------------------------------

function sweepBody() {
  const out = { noses: [...document.querySelectorAll("#sw-noses input:checked")].map((i) => i.value) };
  const text = $("sw-velocities").value.trim();
  // a list is sent as numbers, a range A:B:STEP as the text the server parses; anything else as typed (its 422 says why)
  const list = text.split(/[\s,]+/).filter(Boolean);
  out.velocities = !text.includes(":") && list.length && list.every((t) => /^[+-]?(\d+\.?\d*|\.\d+)(e[+-]?\d+)?$/i.test(t))
    ? list.map(Number) : text;
  out.preset = $("sw-preset").value;
  const n = $("sw-ensemble").value;
  if (n !== "" && Number(n) !== 1) out.ensemble = Number.isInteger(Number(n)) ? Number(n) : n;
  const label = $("sw-label").value.trim();
  if (label) out.label = label;
  if ($("sw-refine").checked) {  // tolerance and budget are the refinement's: sent only with it
    out.refine_limit = true;
    out.tolerance = numberOrText($("sw-tolerance").value);
    out.budget = numberOrText($("sw-budget").value);
  }
  return out;
}

/** A number input's value as a number, or as typed when it is none (its 422 says why). */
const numberOrText = (v) => (v.trim() !== "" && Number.isFinite(Number(v)) ? Number(v) : v);

function showRefineSettings() {
  const on = $("sw-refine").checked;
  $("sw-refine-settings").hidden = !on;
  $("sw-tolerance").disabled = $("sw-budget").disabled = !on;
}

function clearSweepErrors() {
  $("sweep-form-error").hidden = true;
  document.querySelectorAll("#sweep-form .field-error").forEach((e) => { e.hidden = true; e.textContent = ""; });
  document.querySelectorAll("#sweep-form [aria-invalid]").forEach((e) => e.removeAttribute("aria-invalid"));
}

/** A problem+json answer: each error under the field it names (velocities, noses, ...), the rest above the button. */
function showSweepErrors(problem) {
  clearSweepErrors();
  const loose = [];
  let first = null;
  for (const item of problem.errors || []) {
    const name = String(item.field || "").split(".")[0];
    const box = document.querySelector(`#sweep-form [data-sweep-field="${CSS.escape(name)}"]`);
    if (!box) { loose.push(item.field ? `${item.field}: ${item.message}` : item.message); continue; }
    const err = box.querySelector(".field-error");
    const allowed = item.allowed && typeof item.allowed === "object"
      ? ` (allowed: ${Object.entries(item.allowed).map(([k, v]) => `${k} ${v}`).join(", ")})` : "";
    err.textContent = (err.textContent ? err.textContent + "\n" : "") + item.message + allowed;
    err.hidden = false;
    box.querySelectorAll("input, select").forEach((i) => i.setAttribute("aria-invalid", "true"));
    first ||= box.querySelector("input:not([disabled]), select");
  }
  $("sweep-form-error").textContent = `${problem.title || "Error"}${problem.status ? ` (${problem.status})` : ""}: ${problem.detail || ""}`
    + (loose.length ? `\n${loose.join("\n")}` : "");
  $("sweep-form-error").hidden = false;
  (first || $("sweep-form-error")).focus();
}

async function submitSweep(ev) {
  ev.preventDefault();
  clearSweepErrors();
  $("sweep-submit").disabled = true;
  try {
    const r = await write("/sweeps", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(sweepBody()) });
    const data = await r.json().catch(() => ({ status: r.status, title: "No JSON answer" }));
    if (!r.ok) { showSweepErrors(data); return; }
    location.hash = `#/sweeps/${data.id}`;
    refreshSweeps();
  } catch (e) {
    showSweepErrors({ title: "The service does not answer", detail: String(e) });
  } finally { $("sweep-submit").disabled = false; }
}

/** Build the form once (noses from GET /scene-fields, presets from GET /presets) and wire the list. */
export function initSweeps() {
  ready ||= (async () => {
    const [fields, presets] = await Promise.all([getJSON("/scene-fields"), getJSON("/presets")]);
    NOSES = (fields.fields.find((f) => f.path === "projectile.nose") || {}).enum || [];
    $("sw-noses").replaceChildren(...NOSES.map((n, k) => el("label", { class: "check-item" },
      el("input", { type: "checkbox", name: "noses", value: n, id: `sw-nose-${n}`, checked: k < 2 }), ` ${n}`)));
    const names = Object.keys(presets.presets);
    $("sw-preset").replaceChildren(...names.map((p) => el("option", { value: p, text: p })));
    $("sw-preset").value = names.includes(PAGE_PRESET) ? PAGE_PRESET : presets.default;
    $("sweep-form").addEventListener("submit", submitSweep);
    $("sw-refine").addEventListener("change", showRefineSettings);
    showRefineSettings();
    $("sweep-refresh").addEventListener("click", refreshSweeps);
    $("sweep-compare-selected").addEventListener("click", () => { location.hash = `#/sweeps/compare/${[...picked].join(",")}`; });
    $("sweep-cancel").addEventListener("click", () => act("cancel"));
    $("sweep-delete").addEventListener("click", () => act("delete"));
  })();
  ready.catch((e) => { $("sweep-form-error").textContent = `The form could not be built: ${problemText(e.body)}`; $("sweep-form-error").hidden = false; });
  return ready;
}

// --- the list -------------------------------------------------------------------------------------

const planText = (s) => {
  const p = s.plan || {};
  const speeds = p.speeds || [];
  const sp = speeds.length > 4 ? `${short(speeds[0])} to ${short(speeds[speeds.length - 1])} (${speeds.length} speeds)` : speeds.map(short).join(", ");
  return `${(p.noses || []).join(", ")} · ${sp} m/s · ${s.preset || ""}${p.members_per_point > 1 ? ` · ${p.members_per_point} runs per point` : ""}`
    + (p.refine_limit ? ` · refined to ${short(p.tolerance)} m/s, up to ${p.budget} runs` : "");
};

/** A refining sweep's state: the speeds added per nose, the budget left and why it stopped (or that it goes on). */
function refinementText(s) {
  if (!(s.plan || {}).refine_limit) return "";
  const added = Object.values(s.noses || {}).map((n) => {
    const a = ((n.refinement || {}).added || []).map((e) => short(e.added));
    return `${n.nose}: ${a.length ? a.join(", ") + " m/s added" : "none added"}`;
  });
  const why = s.refinement_stopped ? `stopped: ${s.refinement_stopped}` : "refining";
  return `Refinement (${why}; ${s.refinement_budget_left} runs of the budget left): ${added.join("; ")}`;
}

function updatePickButton() {
  const b = $("sweep-compare-selected");
  b.disabled = picked.size !== 2;
  b.textContent = picked.size ? `Compare the two selected (${picked.size} picked)` : "Compare the two selected";
}

export async function refreshSweeps() {
  clearTimeout(listTimer);
  let data;
  try { data = await getJSON("/sweeps?limit=50"); $("sweep-list-error").hidden = true; }
  catch (e) { $("sweep-list-error").textContent = `The sweeps could not be read: ${problemText(e.body)}`; $("sweep-list-error").hidden = false; return; }
  for (const id of [...picked]) if (!data.sweeps.some((s) => s.id === id)) picked.delete(id);
  $("sweep-list").replaceChildren(...(data.sweeps.length ? data.sweeps.map((s) => {
    const pick = el("input", { type: "checkbox", class: "pick", "aria-label": `pick sweep ${s.label || s.id} to compare`, "data-id": s.id,
                               checked: picked.has(s.id) });
    pick.addEventListener("change", () => { if (pick.checked) picked.add(s.id); else picked.delete(s.id); updatePickButton(); });
    return el("li", { class: `job-card${s.id === shown ? " current" : ""}`, "data-id": s.id },
              el("div", { class: "card-top" }, pick, el("a", { class: "job-link", href: `#/sweeps/${s.id}`, text: s.label || planText(s) }),
                 el("span", { class: `status ${s.status}`, text: s.status })),
              el("div", { class: "card-state" }, `${s.points_done} of ${s.points} points`,
                 ACTIVE.has(s.status) ? el("progress", { max: 1, value: s.progress || 0, "aria-label": "progress" }) : null),
              el("div", {}, el("code", { class: "job-code", text: s.id }), s.label ? el("span", { class: "when", text: planText(s) }) : null));
  }) : [el("li", { class: "muted", text: "No sweeps yet: start one above." })]));
  updatePickButton();
  if (data.sweeps.some((s) => ACTIVE.has(s.status)) && !$("sweeps").hidden && !document.hidden) listTimer = setTimeout(refreshSweeps, 2000);
}

/** The form and the list (#/sweeps). */
export async function showSweepForm() {
  stopSweep();
  await initSweeps().catch(() => {});
  refreshSweeps();
}

// --- one sweep -----------------------------------------------------------------------------------

export function stopSweep() { clearTimeout(timer); timer = null; shown = null; }

function stateText(s) {
  const by = s.members_by_status || {};
  const parts = [`${s.points_done} of ${s.points} points done`, `${by.succeeded || 0} of ${s.members} runs succeeded`];
  if (by.running) parts.push(`${by.running} running`);
  if (by.queued) parts.push(`${by.queued} queued`);
  if (by.failed) parts.push(`${by.failed} failed`);
  if (by.cancelled) parts.push(`${by.cancelled} cancelled`);
  if (s.waiting_for) parts.push(s.waiting_for);
  if (s.cancel_requested) parts.push("cancel requested");
  return parts.join(" · ");
}


function limitItems(doc, prefix = "") {
  const unit = speedUnit(doc);
  return Object.values(doc.noses || {}).map((n) => {
    const b = n.ballistic_limit || {}, r = n.recht_ipson || {};
    const v50 = isNum(b.v50) ? `V50 ${fixed(b.v50, 1)} ${unit} (${Math.round((b.level || 0.95) * 100)} % interval ${interval(b.interval, 1)}; ${b.method})`
      : `V50 not yet known (${b.method || "no shots"})`;
    const ri = r.fitted ? `Recht-Ipson fit a ${fixed(r.a, 3)}${isNum(r.a_u) ? ` ± ${fixed(r.a_u, 3)}` : ""}, p ${fixed(r.p, 2)}`
        + `${isNum(r.p_u) ? ` ± ${fixed(r.p_u, 2)}` : ""}, v_bl ${fixed(r.v_bl, 1)}${isNum(r.v_bl_u) ? ` ± ${fixed(r.v_bl_u, 1)}` : ""} ${unit}`
      : `no Recht-Ipson fit (${r.reason || "not fitted"})`;
    return el("li", { "data-nose": n.nose }, el("span", { class: `sw s${colourOf(n.nose)}` }), el("strong", { text: `${prefix}${n.nose}: ` }), `${v50}; ${ri}`);
  });
}

function pointRows(doc) {
  const unit = speedUnit(doc);
  const jobsOf = new Map((doc.point_jobs || []).map((p) => [`${p.nose}@${p.impact_velocity}`, p]));
  const head = el("tr", {}, ...["nose", `v_i (${unit})`, "outcome", "P(perforation)", "95 % interval", `v_r (${unit})`, `± u (${unit})`,
                               "decided", "runs"].map((t) => el("th", { scope: "col", text: t })));
  const rows = [];
  for (const n of Object.values(doc.noses || {})) {
    for (const p of n.curve) {
      const pj = jobsOf.get(`${n.nose}@${p.impact_velocity}`) || { jobs: [] };
      rows.push(el("tr", { "data-nose": n.nose, "data-v": p.impact_velocity },
        el("td", { text: n.nose }), el("td", { class: "num", text: short(p.impact_velocity) }),
        el("td", { text: p.decided ? p.outcome : "UNDECIDED" }),
        el("td", { class: "num", text: fixed(p.perforation_probability, 2) }), el("td", { class: "num", text: interval(p.perforation_interval) }),
        el("td", { class: "num", text: fixed(p.residual_velocity, 2) }),
        el("td", { class: "num", text: isNum(p.residual_velocity_uncertainty) ? fixed(p.residual_velocity_uncertainty, 2) : "none" }),
        el("td", { text: p.decided ? "yes" : "no" }),
        el("td", {}, ...pj.jobs.flatMap((id, k) => [k ? " " : null, el("a", { class: "point-job", href: `#/jobs/${id}`,
          text: pj.jobs.length > 1 ? `run ${k + 1}` : "job", "aria-label": `the job of ${n.nose} at ${short(p.impact_velocity)} ${unit}${pj.jobs.length > 1 ? `, run ${k + 1}` : ""}` })]))));
    }
  }
  // points not on the curve: still running (their jobs, so that a long run can be followed), or ended
  // with no shot (a guard stopped every run: failed_runs, named in the warnings)
  const done = new Set(rows.map((r) => `${r.dataset.nose}@${r.dataset.v}`));
  for (const pj of doc.point_jobs || []) {
    if (done.has(`${pj.nose}@${pj.impact_velocity}`)) continue;
    const stopped = pj.status === "no_shot";
    rows.push(el("tr", { class: stopped ? "pending no-shot" : "pending", "data-nose": pj.nose, "data-v": pj.impact_velocity },
      el("td", { text: pj.nose }), el("td", { class: "num", text: short(pj.impact_velocity) }),
      el("td", { text: stopped ? "no shot: stopped by a guard (see the warnings)" : pj.status, colspan: 6 }),
      el("td", {}, ...pj.jobs.flatMap((id, k) => [k ? " " : null, el("a", { class: "point-job", href: `#/jobs/${id}`, text: pj.jobs.length > 1 ? `run ${k + 1}` : "job" })]))));
  }
  return [head, ...rows];
}

function drawSweep(s) {
  $("sweep-status").textContent = s.status;
  $("sweep-status").className = `status ${s.status}`;
  $("sweep-label").textContent = s.label || "";
  $("sweep-label").hidden = !s.label;
  $("sweep-plan").textContent = planText(s) + ` · fit ${(s.plan || {}).link || "probit"}`;
  const active = ACTIVE.has(s.status) || (s.members_by_status && (s.members_by_status.running || s.members_by_status.queued));
  $("sweep-running").hidden = !active;
  $("sweep-progress").value = s.progress || 0;
  $("sweep-state").textContent = stateText(s);
  $("sweep-cancel").hidden = !active;
  $("sweep-cancel").disabled = !!s.cancel_requested;
  $("sweep-delete").hidden = !!active;
  const err = s.error ? `${s.error.title || "Failed"}: ${s.error.detail || ""}` : s.status === "cancelled" ? "Cancelled: the points done so far stay on the curve." : "";
  $("sweep-error").textContent = err;
  $("sweep-error").hidden = !err;
  const unit = speedUnit(s), noses = Object.values(s.noses || {});
  curvePlot($("sweep-plot"), { sets: [{ name: "", noses }], unit,
    label: `Residual against impact velocity, ${noses.map((n) => `${n.nose}: ${n.curve.length} points`).join("; ")}; `
           + "below, the probability of perforation" });
  $("sweep-limits").replaceChildren(...limitItems(s));
  $("sweep-refinement").textContent = refinementText(s);
  $("sweep-refinement").hidden = !$("sweep-refinement").textContent;
  $("sweep-warnings").textContent = (s.warnings || []).join("\n");
  $("sweep-warnings").hidden = !(s.warnings || []).length;
  $("sweep-table").replaceChildren(...pointRows(s));
  const l = s.links || {};
  $("sweep-downloads").replaceChildren(
    el("li", {}, el("a", { id: "sweep-csv", href: l.curve_csv || `/sweeps/${s.id}/curve.csv`, download: `sweep-${s.id}.csv`, text: "curve.csv" }),
       " (one row per nose and speed, the columns of pdimpact sweep --out)"),
    el("li", {}, el("a", { id: "sweep-png", href: l.curve_png || `/sweeps/${s.id}/curve.png`, download: `sweep-${s.id}.png`, text: "curve.png" }), " (figure)"),
    el("li", {}, el("a", { href: l.curve_svg || `/sweeps/${s.id}/curve.svg`, download: `sweep-${s.id}.svg`, text: "curve.svg" }), " (figure)"),
    el("li", {}, el("a", { href: `/sweeps/${s.id}`, text: "sweep JSON" }), " (everything above)"));
  return active;
}

/** One sweep (#/sweeps/ID), read again once a second while it runs; the reads stop once it ended. */
export async function openSweep(id) {
  stopSweep();
  shown = id;
  polls = 0;
  $("sweep-id").textContent = id;
  $("sweep-error").hidden = true;
  $("sweep-plot").replaceChildren(el("p", { class: "muted", text: "Loading the sweep…" }));
  $("sweep-table").replaceChildren();
  $("sweep-limits").replaceChildren();
  $("sweep-downloads").replaceChildren();
  await initSweeps().catch(() => {});
  const tick = async () => {
    let s;
    try { s = await getJSON(`/sweeps/${id}`); }
    catch (e) {
      if (shown !== id) return;
      $("sweep-error").textContent = e instanceof Problem ? problemText(e.body) : String(e);
      $("sweep-error").hidden = false;
      if (e.status === 404) return;
      s = null;
    }
    if (shown !== id) return;
    const active = s ? drawSweep(s) : true;
    if (active && ++polls < POLL_MAX) timer = setTimeout(tick, POLL_MS);
    else if (s) refreshSweeps();
  };
  await tick();
}

async function act(what) {
  const id = shown;
  if (!id) return;
  if (what === "delete" && !window.confirm(`Delete sweep ${id} with its member jobs and their files?`)) return;
  const r = await write(what === "cancel" ? `/sweeps/${id}/cancel` : `/sweeps/${id}`, { method: what === "cancel" ? "POST" : "DELETE" });
  if (!r.ok) {
    $("sweep-error").textContent = problemText(await r.json().catch(() => ({ status: r.status, title: "Refused" })));
    $("sweep-error").hidden = false;
    return;
  }
  if (what === "delete") { location.hash = "#/sweeps"; return; }
  openSweep(id);
}

// --- two sweeps on one plot -----------------------------------------------------------------------

/** Two sweeps' curves on one plot (#/sweeps/compare/A,B): the first filled, the second hollow. */
export async function showSweepCompare(ids) {
  stopSweep();
  const key = ids.join(",");
  shown = `compare:${key}`;
  $("sweep-compare-error").hidden = true;
  $("sweep-compare-plot").replaceChildren(el("p", { class: "muted", text: `Loading ${ids.length} sweeps…` }));
  await initSweeps().catch(() => {});
  let docs;
  try { docs = await Promise.all(ids.map((id) => getJSON(`/sweeps/${id}`))); }
  catch (e) {
    if (shown !== `compare:${key}`) return;
    $("sweep-compare-error").textContent = `These sweeps cannot be compared: ${problemText(e.body)}`;
    $("sweep-compare-error").hidden = false;
    $("sweep-compare-plot").replaceChildren();
    return;
  }
  if (shown !== `compare:${key}`) return;
  const name = (s, k) => `${k + 1}. ${s.label || s.id.slice(0, 8)}`;
  curvePlot($("sweep-compare-plot"), {
    sets: docs.map((s, k) => ({ name: name(s, k), hollow: k > 0, noses: Object.values(s.noses || {}) })),
    unit: speedUnit(docs[0]),
    label: `Residual against impact velocity of ${docs.length} sweeps: ${docs.map((s, k) => name(s, k)).join(", ")}`,
  });
  $("sweep-compare-limits").replaceChildren(...docs.flatMap((s, k) => [
    el("li", {}, el("a", { href: `#/sweeps/${s.id}`, text: `${name(s, k)} (${s.status}, ${planText(s)})` })), ...limitItems(s, `${k + 1}. `)]));
}
