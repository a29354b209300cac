// The new-job form: one control per scene field, built from GET /scene-fields (type, unit, range,
// whether null is a value) and filled with the chosen preset's values from GET /presets. Only the
// fields that differ from the preset are sent. The server's 422 errors name the field path: each is
// shown under its field.
import { TOKEN_KEY, getJSON } from "./api.js";
import { $, el, short, unitText } from "./fmt.js";

const TITLES = { plate: "Plate", projectile: "Projectile", material: "Material", numerics: "Numerics" };
const OPEN = new Set(["plate", "projectile"]);  // sections shown open: what most runs change
// projectile.nose and projectile.impact_velocity are the request's top-level fields
const TOP = { "projectile.nose": "nose", "projectile.impact_velocity": "impact_velocity" };
const PAGE_PRESET = "tiny";  // the page starts from the quick preset: a first job in seconds, not minutes

let FIELDS = [], PRESETS = {}, ENSEMBLE = {};
const controlId = (path) => `f-${path.replace(/\./g, "-")}`;

function rangeText(f) {
  const u = f.unit && f.unit !== "-" && f.unit !== "dx" ? ` ${unitText(f.unit)}` : "";
  const lo = "exclusiveMinimum" in f ? `> ${short(f.exclusiveMinimum)}` : "minimum" in f ? `≥ ${short(f.minimum)}` : "";
  const hi = "exclusiveMaximum" in f ? `< ${short(f.exclusiveMaximum)}` : "maximum" in f ? `≤ ${short(f.maximum)}` : "";
  return [lo, hi].filter(Boolean).map((t) => t + u).join(" and ");
}

const NAMES = { youngs_modulus: "Young's modulus", dx: "Lattice spacing dx", dt: "Time step dt", dt_safety: "dt safety factor" };

function labelText(f) {
  const plain = f.name.replace(/_deg$/, "").replace(/_/g, " ");
  const name = NAMES[f.name] || plain[0].toUpperCase() + plain.slice(1);
  return f.unit ? `${name} (${unitText(f.unit)})` : name;
}

// the description without the unit the label already gives ("sheet thickness, m" -> "sheet thickness")
const describedText = (f) => (f.description === f.unit ? "" : f.description.replace(`, ${f.unit}`, ""));

function numberInput(f, id, name) {
  const attrs = { id, name, type: "number", step: f.type === "integer" ? "1" : "any" };
  // the browser's own check stops what is plainly out of range; a strict bound (> 0.0001) and the
  // checks across fields are the server's, shown under the field
  if ("minimum" in f) attrs.min = f.minimum; else if ("exclusiveMinimum" in f) attrs.min = f.exclusiveMinimum;
  if ("maximum" in f) attrs.max = f.maximum; else if ("exclusiveMaximum" in f) attrs.max = f.exclusiveMaximum;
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
                  [rangeText(f), f.nullable ? "empty = none" : "", describedText(f)].filter(Boolean).join(" · "));
  const error = el("p", { id: `${id}-error`, class: "field-error", hidden: true });
  const described = `${id}-hint ${id}-error`;
  (f.type === "array" ? [...input.querySelectorAll("input")] : [input]).forEach((i) => i.setAttribute("aria-describedby", described));
  if ("fixed" in f) { input.readOnly = true; input.setAttribute("aria-readonly", "true"); }
  const label = el("label", { for: f.type === "array" ? `${id}-0` : id, text: labelText(f) });
  const box = el("div", { class: `field${f.type === "boolean" ? " check" : ""}`, "data-path": path },
                 ...(f.type === "boolean" ? [input, label] : [label, input]), hint, error);
  box.field = f;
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

function setValue(box, v) {
  const f = box.field, inp = box.querySelector("input, select");
  if (f.type === "boolean") inp.checked = !!v;
  else if (f.type === "array") box.querySelectorAll("input").forEach((i, j) => { i.value = v ? short(v[j]) : ""; });
  else if (f.type === "number" || f.type === "integer") inp.value = v === null || v === undefined ? "" : short(v);
  else inp.value = v;
}

// the control's value as JSON, null for an empty nullable field; undefined: not a valid entry
function getValue(box) {
  const f = box.field, inp = box.querySelector("input, select");
  if (f.type === "boolean") return inp.checked;
  if (f.type === "array") return [...box.querySelectorAll("input")].map((i) => (i.value === "" ? undefined : Number(i.value)));
  if (f.type === "number" || f.type === "integer") {
    if (inp.validity.badInput) return undefined;
    if (inp.value === "") return f.nullable ? null : undefined;
    return Number(inp.value);
  }
  return inp.value;
}

/** Fill every field from a scene (a preset's, or a job's own scene to run it again changed). */
export function fill(scene, presetName) {
  if (presetName && presetName in PRESETS) $("f-preset").value = presetName;
  for (const box of boxes()) setValue(box, scene[box.field.section][box.field.name]);
  clearErrors();
  preview();
}

const presetScene = () => PRESETS[$("f-preset").value];

/** The POST /jobs body: preset, nose, impact velocity, and each section field the user changed. */
export function body() {
  const base = presetScene(), out = { preset: $("f-preset").value };
  const bad = [];
  for (const box of boxes()) {
    const f = box.field, v = getValue(box);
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
  return { body: out, bad };
}

function preview() {
  const { body: b } = body();
  const token = sessionStorage.getItem(TOKEN_KEY) ? " -H 'Authorization: Bearer $PDIMPACT_TOKEN'" : "";
  $("request-curl").textContent = `curl -s -X POST ${location.origin}/jobs -H 'Content-Type: application/json'${token} \\\n  -d '${JSON.stringify(b)}'`;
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

function allowedText(allowed, unit) {
  const sym = { gt: ">", ge: "≥", lt: "<", le: "≤" };
  const u = unit && unit !== "-" && unit !== "dx" ? ` ${unitText(unit)}` : "";
  return Object.entries(allowed).map(([k, v]) => (k in sym ? `${sym[k]} ${short(v)}${u}` : `${k.replace(/_/g, " ")} ${short(v)}`)).join(", ");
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
    const unit = box.field ? box.field.unit : null;
    const allowed = item.allowed ? ` (allowed: ${allowedText(item.allowed, unit)})` : "";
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
  const [fields, presets] = await Promise.all([getJSON("/scene-fields"), getJSON("/presets")]);
  FIELDS = fields.fields; PRESETS = presets.presets; ENSEMBLE = fields.ensemble;
  const holder = $("form-fields");
  const top = el("fieldset", { class: "top" }, el("legend", { text: "Impact" }), presetBox());
  for (const path of Object.keys(TOP)) top.append(fieldBox(FIELDS.find((f) => f.path === path)));
  top.append(ensembleBox());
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
    preview();
  });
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
    try { await onSubmit(b); } finally { $("submit").disabled = false; }
  });
}
