// The job list: the newest jobs with their label, when they were submitted, status, progress, time
// left and v_r; each opens by its link (keyboard and screen reader alike), active ones can be
// cancelled, finished ones deleted or picked to compare. "Find" searches the label, id, nose and
// preset on the server (GET /jobs?q=); "Show older jobs" pages past the newest 20. Cards are updated
// in place, so a refresh never takes the focus away from a control.
import { getJSON, problemText, write } from "./api.js";
import { $, ACTIVE, duration, el, fixed, timeLeft } from "./fmt.js";

const LIMIT = 20, MAX_LIMIT = 500;  // GET /jobs takes at most 500 a page
const POLL_ACTIVE_MS = 1500, POLL_IDLE_MS = 15000;
const cards = new Map();   // id -> {li, parts}
const picked = new Set();  // ids picked to compare
let timer = null, current = null;
let query = "", pages = 1;  // the search, and how many pages of LIMIT are on show

export const pickedIds = () => [...picked];

// the submission time as a lab notebook has it: date and time, local
function when(iso) {
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return "";
  const p = (n) => String(n).padStart(2, "0");
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
}

function describe(j) {
  const what = [j.nose, j.impact_velocity !== null && j.impact_velocity !== undefined ? `${j.impact_velocity} m/s` : null,
                j.preset].filter(Boolean).join(", ");
  return j.ensemble_members ? `${what}, ensemble of ${j.ensemble_members.length}` : what;
}

// the line under the title: what the job is doing, or what it gave
export function stateText(j) {
  if (j.status === "queued") return j.waiting_for ? `queued: ${j.waiting_for}` : "queued";
  if (j.status === "running") {
    const left = timeLeft(j);
    return `${Math.round(j.progress * 100)} %` + (left === null ? ", estimating time left" : `, about ${duration(left)} left`);
  }
  if (j.status === "succeeded") {
    const r = j.result || {};
    if (r.decided === false) return `UNDECIDED, v_r ≤ ${fixed(r.residual_velocity, 2)} m/s (provisional)`;
    const u = r.residual_velocity_uncertainty;
    return `${r.outcome}, v_r ${fixed(r.residual_velocity, 2)}${u ? ` ± ${fixed(u, 2)}` : ""} m/s`;
  }
  return j.status + (j.error && j.error.title ? `: ${j.error.title}` : "");
}

function makeCard(j) {
  const parts = {
    pick: el("input", { type: "checkbox", class: "pick", "aria-label": `Pick job ${j.id} to compare` }),
    link: el("a", { href: `#/jobs/${j.id}`, class: "job-link" }),
    status: el("span", { class: "status" }),
    id: el("code", { class: "job-code", text: j.id }),
    progress: el("progress", { max: 1, value: 0, "aria-label": `progress of job ${j.id}` }),
    state: el("span", { class: "state" }),
    cancel: el("button", { type: "button", class: "cancel-job", "aria-label": `Cancel job ${j.id}`, text: "Cancel" }),
    remove: el("button", { type: "button", class: "delete-job", "aria-label": `Delete job ${j.id}`, text: "Delete" }),
    label: el("span", { class: "label" }),
    when: el("time", { class: "when" }),
  };
  parts.remove.addEventListener("click", async () => {
    if (!window.confirm(`Delete job ${j.id} and its result files?`)) return;
    parts.remove.disabled = true;
    const r = await write(`/jobs/${j.id}`, { method: "DELETE" });
    if (!r.ok) { showError(problemText(await r.json().catch(() => null))); parts.remove.disabled = false; return; }
    picked.delete(j.id);
    if (current === j.id) location.hash = "#/";
    await refresh();
  });
  parts.pick.addEventListener("change", () => {
    if (parts.pick.checked) picked.add(j.id); else picked.delete(j.id);
    updateCompareButton();
  });
  parts.cancel.addEventListener("click", async () => {
    parts.cancel.disabled = true;
    const r = await write(`/jobs/${j.id}/cancel`, { method: "POST" });
    if (!r.ok) showError(problemText(await r.json().catch(() => null)));
    await refresh();
  });
  const li = el("li", { class: "job-card", "data-id": j.id },
                el("div", { class: "card-top" }, parts.pick, parts.link, parts.status), parts.label,
                el("div", { class: "card-state" }, parts.state, parts.progress, parts.cancel, parts.remove),
                el("div", {}, parts.id, parts.when));
  return { li, parts };
}

function updateCard(card, j) {
  const p = card.parts;
  p.link.textContent = describe(j) || j.id;
  p.status.textContent = j.status + (j.cached ? " (cached)" : "");
  p.status.className = `status ${j.status}`;
  p.state.textContent = stateText(j);
  p.progress.hidden = !ACTIVE.has(j.status);
  p.progress.value = j.progress || 0;
  p.cancel.hidden = !ACTIVE.has(j.status);
  p.cancel.disabled = !!j.cancel_requested;
  p.remove.hidden = ACTIVE.has(j.status);
  p.label.textContent = j.label || "";
  p.label.hidden = !j.label;
  p.when.textContent = j.created_at ? `submitted ${when(j.created_at)}` : "";
  if (j.created_at) p.when.setAttribute("datetime", j.created_at);
  // a comparison plots histories: only a succeeded job has one (an ensemble's are its members')
  const comparable = j.status === "succeeded" && !j.ensemble_members;
  p.pick.disabled = !comparable;
  p.pick.title = comparable ? "" : "only a succeeded single run has a history to compare";
  if (!comparable) { p.pick.checked = false; picked.delete(j.id); }
  p.pick.checked = picked.has(j.id);
  card.li.classList.toggle("current", j.id === current);
  if (j.id === current) p.link.setAttribute("aria-current", "page"); else p.link.removeAttribute("aria-current");
}

function updateCompareButton() {
  const b = $("compare-selected");
  b.disabled = picked.size < 2;
  b.textContent = picked.size ? `Compare selected (${picked.size})` : "Compare selected";
}

function showError(text) { $("list-error").textContent = text; $("list-error").hidden = !text; }

export async function refresh() {
  clearTimeout(timer);
  let data;
  try {
    const q = query ? `&q=${encodeURIComponent(query)}` : "";
    data = await getJSON(`/jobs?limit=${Math.min(MAX_LIMIT, LIMIT * pages)}${q}`);
    showError("");
  } catch (e) {
    showError(`The job list could not be read: ${problemText(e.body)}`);
    timer = setTimeout(refresh, POLL_IDLE_MS);
    return;
  }
  const list = $("jobs"), seen = new Set();
  list.querySelectorAll("li.empty").forEach((e) => e.remove());
  let prev = null;
  for (const j of data.jobs) {
    seen.add(j.id);
    let card = cards.get(j.id);
    if (!card) { card = makeCard(j); cards.set(j.id, card); }
    updateCard(card, j);
    const want = prev ? prev.nextSibling : list.firstChild;
    if (want !== card.li) list.insertBefore(card.li, want);
    prev = card.li;
  }
  for (const [id, card] of cards) if (!seen.has(id)) { card.li.remove(); cards.delete(id); }
  if (!data.jobs.length) {
    list.replaceChildren(el("li", { class: "muted empty", text: query ? "No job matches." : "No jobs yet: submit one." }));
  }
  $("job-count").textContent = `${data.jobs.length} of ${data.total} job${data.total === 1 ? "" : "s"}`
    + (query ? ` matching “${query}”` : "");
  $("more-jobs").hidden = !(data.total > data.jobs.length && data.jobs.length < MAX_LIMIT);
  updateCompareButton();
  const busy = data.jobs.some((j) => ACTIVE.has(j.status));
  timer = setTimeout(refresh, busy && !document.hidden ? POLL_ACTIVE_MS : POLL_IDLE_MS);
}

/** Mark the job on show; pre-pick the jobs of a comparison. */
export function setCurrent(id, compareIds = null) {
  current = id;
  if (compareIds) { picked.clear(); compareIds.forEach((x) => picked.add(x)); }
  for (const [jid, card] of cards) {
    card.li.classList.toggle("current", jid === current);
    if (jid === current) card.parts.link.setAttribute("aria-current", "page"); else card.parts.link.removeAttribute("aria-current");
    card.parts.pick.checked = picked.has(jid);
  }
  updateCompareButton();
}

export function initJobs() {
  $("refresh").addEventListener("click", refresh);
  let typing = null;
  $("job-filter").addEventListener("input", () => {
    clearTimeout(typing);
    typing = setTimeout(() => { query = $("job-filter").value.trim(); pages = 1; refresh(); }, 250);
  });
  $("more-jobs").addEventListener("click", () => { pages += 1; refresh(); });
  $("compare-selected").addEventListener("click", () => { location.hash = `#/compare/${[...picked].join(",")}`; });
  document.addEventListener("visibilitychange", () => { if (!document.hidden) refresh(); });
  refresh();
}
