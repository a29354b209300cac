// The new-job form: one control per scene field, built from GET /scene-fields (type, unit, range,
// whether null is a value) and filled with the chosen preset's values from GET /presets. Lengths are
// shown in mm, times in µs (the step in ns), masses in g; the request is SI. Only the fields the user
// changed are sent: a field still showing the preset's value (rounded for display) is left out, so the
// page and curl give one scene one scene_hash. Fields that do not apply to the chosen nose are hidden.
// Before it is sent the scene is priced (POST /estimate): points, steps, a time range; a scene far
// beyond the presets asks for confirmation. The server's 422 errors name the field path: each is
// shown under its field.
import { TOKEN_KEY, getJSON } from "./api.js";
import { $, duration, el, fromSI, short, shownUnit, toSI, unitText, us } from "./fmt.js";

const TITLES = { plate: "Plate", projectile: "Projectile", material: "Material", numerics: "Numerics" };
const OPEN = new Set(["plate", "projectile"]);  // sections shown open: what most runs change
// projectile.nose and projectile.impact_velocity are the request's top-level fields
const TOP = { "projectile.nose": "nose", "projectile.impact_velocity": "impact_velocity" };
const PAGE_PRESET = "tiny";  // the page starts from the quick preset: a first job in seconds, not minutes

let FIELDS = [], PRESETS = {}, ENSEMBLE = {}, LIMITS = {};
let priced = null;  // the last estimate of what the form would send: {key, estimate} or {key, error}
const controlId = (path) => `f-${path.replace(/\./g, "-")}`;

function rangeText(f) {
  const { unit, scale } = shownUnit(f);
  const u = unit && unit !== "-" && unit !== "dx" ? ` ${unitText(unit)}` : "";
  const v = (x) => short(fromSI(x, scale));
  const lo = "exclusiveMinimum" in f ? `> ${v(f.exclusiveMinimum)}` : "minimum" in f ? `≥ ${v(f.minimum)}` : "";
  const hi = "exclusiveMaximum" in f ? `< ${v(f.exclusiveMaximum)}` : "maximum" in f ? `≤ ${v(f.maximum)}` : "";
  return [lo, hi].filter(Boolean).map((t) => t + u).join(" and ");
}

// the service's own limit where it is tighter than the field's range (GET /health limits)
function limitText(f) {
  if ((f.path === "numerics.max_time" || f.path === "numerics.end_time") && LIMITS.max_end_time) {
    return `this service runs at most ${us(LIMITS.max_end_time, 0)}`;
  }
  return "";
}

const NAMES = { youngs_modulus: "Young's modulus", dx: "Lattice spacing dx", dt: "Time step dt", dt_safety: "dt safety factor" };

function labelText(f) {
  const plain = f.name.replace(/_deg$/, "").replace(/_/g, " ");
  const name = NAMES[f.name] || plain[0].toUpperCase() + plain.slice(1);
  return f.unit ? `${name} (${unitText(shownUnit(f).unit)})` : name;
}

// the engine's descriptions read as words, not Python: "None = horizon_factor * dx" -> "empty = horizon factor × dx"
const WORDS = [[/\bNone\b/g, "empty"], [/ \* /g, " × "], [/<=/g, "≤"], [/>=/g, "≥"], [/\bdelta\b/g, "δ"], [/\|xi\|/g, "|ξ|"],
               [/\b(horizon_factor|dt_safety|ultimate_stretch|max_time)\b/g, (m) => m.replace(/_/g, " ")]];
// the description without the unit the label already gives ("sheet thickness, m" -> "sheet thickness")
function describedText(f) {
  if (f.description === f.unit) return "";
  let text = f.description.replace(`, ${f.unit}`, "");
  for (const [from, to] of WORDS) text = text.replace(from, to);
  return text;
}

// the nose a field belongs to ("conical nose: included apex angle"), or null: it applies to all
const noseOf = (f) => (f.description.match(/^(conical|blunt|hemispherical) nose:/) || [])[1] || null;

function numberInput(f, id, name) {
  const attrs = { id, name, type: "number", step: f.type === "integer" ? "1" : "any" };
  const { scale } = shownUnit(f);
  // the browser's own check stops what is plainly out of range; a strict bound (> 0.1 mm) and the
  // checks across fields are the server's, shown under the field
  if ("minimum" in f) attrs.min = fromSI(f.minimum, scale); else if ("exclusiveMinimum" in f) attrs.min = fromSI(f.exclusiveMinimum, scale);
  if ("maximum" in f) attrs.max = fromSI(f.maximum, scale); else if ("exclusiveMaximum" in f) attrs.max = fromSI(f.exclusiveMaximum, scale);
  if (f.nullable) attrs.placeholder = "none";
  return el("input", attrs);
}

function control(f, id, name) {
  if (f.enum) return el("select", { id, name }, ...f.enum.map((v) => el("option", { value: v, text: v })));
  if (f.type === "boolean") return el("input", { id, name, type: "checkbox" });
  if (f.type === "array") {
    return el("span", { class: "pair", id }, ...f.items.map((_, j) => {
      const inp = numberInput({ ...f, ...f.items[j], type: "number" }, `${id}-${j}`, `${name}.${j}`);
      inp.setAttribute("aria-label", `${f.title} ${"xy"[j] || j}`);  // the range is the engine's check, in the hint
      return inp;
    }));
  }
  return numberInput(f, id, name);
}

function fieldBox(f) {
  const path = f.path, id = controlId(path), name = TOP[path] || path;
  const input = control(f, id, name);
  const hint = el("small", { id: `${id}-hint`, class: "hint" },
                  [rangeText(f), limitText(f), f.nullable ? "empty = none" : "", describedText(f)].filter(Boolean).join(" · "));
  const error = el("p", { id: `${id}-error`, class: "field-error", hidden: true });
  const described = `${id}-hint ${id}-error`;
  (f.type === "array" ? [...input.querySelectorAll("input")] : [input]).forEach((i) => i.setAttribute("aria-describedby", described));
  if ("fixed" in f) { input.readOnly = true; input.setAttribute("aria-readonly", "true"); }
  const label = el("label", { for: f.type === "array" ? `${id}-0` : id, text: labelText(f) });
  const box = el("div", { class: `field${f.type === "boolean" ? " check" : ""}`, "data-path": path },
                 ...(f.type === "boolean" ? [input, label] : [label, input]), hint, error);
  box.field = f;
  box.nose = noseOf(f);
  if (box.nose) box.dataset.nose = box.nose;
  return box;
}

function presetBox() {
  const id = "f-preset";
  const sel = el("select", { id, name: "preset", "aria-describedby": `${id}-hint ${id}-error` },
                 ...Object.keys(PRESETS).map((p) => el("option", { value: p, text: p })));
  sel.value = PAGE_PRESET in PRESETS ? PAGE_PRESET : Object.keys(PRESETS)[0];
  return el("div", { class: "field", "data-path": "preset" }, el("label", { for: id, text: "Preset" }), sel,
            el("small", { id: `${id}-hint`, class: "hint", text: "the scene the fields start from: tiny runs in seconds, standard in minutes" }),
            el("p", { id: `${id}-error`, class: "field-error", hidden: true }));
}

function labelBox() {
  const id = "f-label";
  return el("div", { class: "field", "data-path": "label" },
            el("label", { for: id, text: "Label" }),
            el("input", { id, name: "label", type: "text", maxlength: 200, placeholder: "e.g. plate B7, second shot",
                          "aria-describedby": `${id}-hint ${id}-error` }),
            el("small", { id: `${id}-hint`, class: "hint", text: "free text to find this job by in the list; not part of the scene" }),
            el("p", { id: `${id}-error`, class: "field-error", hidden: true }));
}

function ensembleBox() {
  const id = "f-ensemble";
  return el("div", { class: "field", "data-path": "ensemble" },
            el("label", { for: id, text: "Ensemble members" }),
            el("input", { id, name: "ensemble", type: "number", min: 1, max: ENSEMBLE.maximum, step: 1, value: 1,
                          "aria-describedby": `${id}-hint ${id}-error` }),
            el("small", { id: `${id}-hint`, class: "hint",
                          text: `1 = a single run; ${ENSEMBLE.minimum} to ${ENSEMBLE.maximum}: that many runs with the lattice shifted under the impact point (full plate), reported as one job with its spread` }),
            el("p", { id: `${id}-error`, class: "field-error", hidden: true }));
}

const boxes = () => [...document.querySelectorAll("#form-fields .field[data-path]")].filter((b) => b.field);

// what a control shows for a value: the text of an input, a checkbox's state (display units)
function shown(f, v) {
  const { scale } = shownUnit(f);
  if (f.type === "boolean") return !!v;
  if (f.type === "array") return (v || []).map((x) => short(fromSI(x, scale)));
  if (f.type === "number" || f.type === "integer") return v === null || v === undefined ? "" : short(fromSI(v, scale));
  return v;
}

function setValue(box, v) {
  const f = box.field, inp = box.querySelector("input, select"), text = shown(f, v);
  if (f.type === "boolean") inp.checked = text;
  else if (f.type === "array") box.querySelectorAll("input").forEach((i, j) => { i.value = text[j] ?? ""; });
  else inp.value = text;
}

// what the control shows now, comparable with shown()
function current(box) {
  const f = box.field, inp = box.querySelector("input, select");
  if (f.type === "boolean") return inp.checked;
  if (f.type === "array") return [...box.querySelectorAll("input")].map((i) => i.value);
  return inp.value;
}

// the control's value as JSON (SI), null for an empty nullable field; undefined: not a valid entry
function getValue(box) {
  const f = box.field, inp = box.querySelector("input, select"), { scale } = shownUnit(f);
  if (f.type === "boolean") return inp.checked;
  if (f.type === "array") return [...box.querySelectorAll("input")].map((i) => (i.value === "" ? undefined : toSI(Number(i.value), scale)));
  if (f.type === "number" || f.type === "integer") {
    if (inp.validity.badInput) return undefined;
    if (inp.value === "") return f.nullable ? null : undefined;
    return toSI(Number(inp.value), scale);
  }
  return inp.value;
}

// fields of another nose are hidden (and never sent)
function showNoseFields() {
  const nose = $(controlId("projectile.nose")).value;
  for (const box of boxes()) if (box.nose) box.hidden = box.nose !== nose;
}

/** Fill every field from a scene (a preset's, or a job's own scene to run it again changed). */
export function fill(scene, presetName) {
  if (presetName && presetName in PRESETS) $("f-preset").value = presetName;
  for (const box of boxes()) setValue(box, scene[box.field.section][box.field.name]);
  showNoseFields();
  clearErrors();
  preview();
}

const presetScene = () => PRESETS[$("f-preset").value];

/** The POST /jobs body: preset, nose, impact velocity, label, and each section field the user changed
 *  (a field that shows the preset's value as the form shows it is the preset's: not sent). */
export function body() {
  const base = presetScene(), out = { preset: $("f-preset").value };
  const bad = [];
  for (const box of boxes()) {
    const f = box.field;
    if (box.hidden) continue;  // another nose's field
    if (!(f.path in TOP) && JSON.stringify(current(box)) === JSON.stringify(shown(f, base[f.section][f.name]))) continue;
    const v = getValue(box);
    if (v === undefined || (Array.isArray(v) && v.includes(undefined))) {
      const typo = [...box.querySelectorAll("input")].some((i) => i.validity.badInput);
      if (typo || f.type === "array") bad.push({ field: f.path, message: f.type === "array" ? "give both numbers" : "not a number" });
      continue;  // left empty: the preset's value
    }
    if (f.path in TOP) { out[TOP[f.path]] = v; continue; }
    if (JSON.stringify(v) === JSON.stringify(base[f.section][f.name])) continue;
    (out[f.section] ||= {})[f.name] = v;
  }
  const n = $("f-ensemble").value;
  if (n !== "" && Number(n) !== 1) out.ensemble = Number(n);
  const label = $("f-label").value.trim();
  if (label) out.label = label;
  return { body: out, bad };
}

function preview() {
  const { body: b, bad } = body();
  const token = sessionStorage.getItem(TOKEN_KEY) ? " -H 'Authorization: Bearer $PDIMPACT_TOKEN'" : "";
  $("request-curl").textContent = `curl -s -X POST ${location.origin}/jobs -H 'Content-Type: application/json'${token} \\\n  -d '${JSON.stringify(b)}'`;
  if (!bad.length) schedulePrice(b);
}

// the estimate of what the form would send, asked for once typing pauses
let priceTimer = null;
function schedulePrice(b) {
  const key = JSON.stringify(b);
  if (priced && priced.key === key) return;
  clearTimeout(priceTimer);
  priceTimer = setTimeout(() => price(b), 250);
}

async function price(b) {
  const key = JSON.stringify(b);
  let answer;
  try {
    const r = await fetch("/estimate", { method: "POST", headers: { "Content-Type": "application/json", Accept: "application/json" }, body: key });
    answer = await r.json();
    if (!r.ok) answer = { error: answer };
  } catch (e) { answer = { error: { detail: String(e) } }; }
  if (JSON.stringify(body().body) !== key) return;  // the form changed meanwhile: a newer estimate follows
  priced = { key, ...answer };
  $("estimate").textContent = answer.estimate ? estimateText(answer.estimate)
    : `No estimate: ${(answer.error && (answer.error.detail || answer.error.title)) || "the service did not answer"}`;
  $("estimate").classList.toggle("warn", !!(answer.estimate && answer.estimate.large));
}

/** One line on what a run costs (the estimate of POST /estimate or of the 202). */
export function estimateText(e) {
  const w = e.wall_time_s, n = (x) => Math.round(x).toLocaleString("en");
  const members = e.members > 1 ? ` × ${e.members} members` : "";
  const [lo, hi] = [duration(w.low), duration(w.high)];
  const range = lo === hi ? `about ${lo}` : `${lo} to ${hi}`;
  return `${n(e.points)} points${members} · ${n(e.steps_to_expected_end)} steps to the expected end at ${us(e.expected_end_time)} `
    + `(at most ${n(e.steps_to_cap)} to the cap) · ${range} on this service's workers`
    + (e.large ? ` · ${e.large_reason}` : "");
}

async function pricedNow(b) {
  const key = JSON.stringify(b);
  if (!priced || priced.key !== key) { clearTimeout(priceTimer); await price(b); }
  return priced && priced.key === key ? priced.estimate : null;
}

export function clearErrors() {
  $("form-error").hidden = true;
  document.querySelectorAll("#form-fields .field-error").forEach((e) => { e.hidden = true; e.textContent = ""; });
  document.querySelectorAll("#form-fields [aria-invalid]").forEach((e) => e.removeAttribute("aria-invalid"));
}

// the box of the field an error names: "impact_velocity" and "projectile.impact_velocity" are the
// same control; "numerics.registration.1" is the registration pair
function boxFor(path) {
  if (!path) return null;
  const name = Object.entries(TOP).find(([, top]) => top === path)?.[0] || path;
  for (const candidate of [name, name.replace(/\.\d+$/, "")]) {
    const box = document.querySelector(`#form-fields .field[data-path="${CSS.escape(candidate)}"]`);
    if (box) return box;
  }
  return null;
}

function allowedText(allowed, f) {
  const sym = { gt: ">", ge: "≥", lt: "<", le: "≤" };
  const { unit, scale } = f ? shownUnit(f) : { unit: null, scale: 1 };
  const u = unit && unit !== "-" && unit !== "dx" ? ` ${unitText(unit)}` : "";
  return Object.entries(allowed).map(([k, v]) => (k in sym && typeof v === "number" ? `${sym[k]} ${short(fromSI(v, scale))}${u}`
                                                  : `${k.replace(/_/g, " ")} ${typeof v === "number" ? short(v) : v}`)).join(", ");
}

/** Show a problem+json answer: each error under the field it names, the rest above the buttons. */
export function showErrors(problem) {
  clearErrors();
  const loose = [];
  let first = null;
  for (const item of problem.errors || []) {
    const box = boxFor(item.field);
    if (!box) { loose.push(item.field ? `${item.field}: ${item.message}` : item.message); continue; }
    const err = box.querySelector(".field-error");
    const allowed = item.allowed ? ` (allowed: ${allowedText(item.allowed, box.field)})` : "";
    err.textContent = (err.textContent ? err.textContent + "\n" : "") + `${item.message}${allowed}`;
    err.hidden = false;
    box.querySelectorAll("input, select").forEach((i) => i.setAttribute("aria-invalid", "true"));
    const section = box.closest("details");
    if (section) section.open = true;
    first ||= box.querySelector("input, select");
  }
  const fields = (problem.errors || []).length - loose.length;
  const summary = `${problem.title || "Error"}${problem.status ? ` (${problem.status})` : ""}: ${problem.detail || ""}`;
  $("form-error").textContent = summary + (fields ? `\n${fields === 1 ? "The field" : `${fields} fields`} marked below ${fields === 1 ? "needs" : "need"} a change.` : "")
    + (loose.length ? `\n${loose.join("\n")}` : "");
  $("form-error").hidden = false;
  (first || $("form-error")).focus?.();
}

/** Build the form; onSubmit(body) posts it. */
export async function initForm(onSubmit) {
  const [fields, presets, health] = await Promise.all([getJSON("/scene-fields"), getJSON("/presets"),
                                                      getJSON("/health").catch(() => ({}))]);
  FIELDS = fields.fields; PRESETS = presets.presets; ENSEMBLE = fields.ensemble; LIMITS = health.limits || {};
  const holder = $("form-fields");
  const top = el("fieldset", { class: "top" }, el("legend", { text: "Impact" }), presetBox());
  for (const path of Object.keys(TOP)) top.append(fieldBox(FIELDS.find((f) => f.path === path)));
  top.append(ensembleBox(), labelBox());
  const sections = Object.keys(TITLES).map((s) => {
    const mine = FIELDS.filter((f) => f.section === s && !(f.path in TOP));
    return el("details", { class: "section", open: OPEN.has(s), "data-section": s },
              el("summary", { text: `${TITLES[s]} (${mine.length} fields)` }),
              el("div", { class: "grid" }, ...mine.map(fieldBox)));
  });
  holder.replaceChildren(top, ...sections);
  fill(presetScene());
  $("f-preset").addEventListener("change", () => {
    const keep = { nose: $(controlId("projectile.nose")).value, v: $(controlId("projectile.impact_velocity")).value };
    fill(presetScene());
    $(controlId("projectile.nose")).value = keep.nose; $(controlId("projectile.impact_velocity")).value = keep.v;
    showNoseFields();
    preview();
  });
  $(controlId("projectile.nose")).addEventListener("change", showNoseFields);
  $("reset-form").addEventListener("click", () => fill(presetScene()));
  const form = $("job-form");
  form.addEventListener("input", preview);
  form.addEventListener("change", preview);
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    clearErrors();
    const { body: b, bad } = body();
    if (bad.length) { showErrors({ title: "Not sent", detail: "some fields are not numbers", errors: bad }); return; }
    $("submit").disabled = true;
    try {
      const e = await pricedNow(b);  // a scene far beyond the presets runs only once confirmed
      if (e && e.large && !window.confirm(`This scene is far beyond the presets: ${estimateText(e)}. Run it?`)) return;
      await onSubmit(b);
    } finally { $("submit").disabled = false; }
  });
}
