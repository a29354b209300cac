// pdimpact lab page: the entry point. The route is in the URL (#/jobs/ID, #/compare/ID,ID, #/ for a new
// job; #/sweeps, #/sweeps/ID, #/sweeps/compare/ID,ID for sweeps), so a reload keeps the view and a
// link can be shared; each route change scrolls to its view and focuses its heading (on a phone the
// list sits below: the view must not stay off-screen).
// The job on show is followed over Server-Sent Events (GET /jobs/{id}/events) until it ends; its end
// is told in the tab title and, where the user allowed it, a browser notification.
import { Problem, forgetToken, getJSON, problemText, showTokenState, write } from "./api.js";
import { showCompare } from "./compare.js";
import { $ } from "./fmt.js";
import { estimateText, fill, initForm, showErrors } from "./form.js";
import { resetJob, showScene, update } from "./job.js";
import { initJobs, refresh, setCurrent } from "./jobs.js";
import { openSweep, showSweepCompare, showSweepForm, stopSweep } from "./sweep.js";

let source = null;   // the EventSource of the job on show
let current = null;  // its id
let scene = null;    // its scene and preset, for "New job from this scene"
let routed = false;
const estimates = new Map();  // id -> the estimate its 202 gave (this tab's own submissions)  // the first route is the page's load: it keeps the browser's scroll position
const TITLE = document.title;
const HEADINGS = { new: "new-title", job: "job-title", compare: "compare-title", sweeps: "sweeps-title", sweep: "sweep-title",
                   "sweep-compare": "sweep-compare-title" };

function view(name) {
  for (const v of Object.keys(HEADINGS)) $(v).hidden = v !== name;
  document.title = TITLE;
  if (routed || location.hash.length > 2) {  // a route change, or a link straight to a job: go there
    const h = $(HEADINGS[name]);
    h.scrollIntoView({ block: "start" });
    h.focus({ preventScroll: true });
  }
  routed = true;
}

// the tab title (and a notification, if allowed) once the job on show ends
function tellEnd(job) {
  const r = job.result || {};
  const what = job.status === "succeeded"
    ? (r.decided === false ? "UNDECIDED" : `${r.outcome}, v_r ${Number(r.residual_velocity).toFixed(1)} m/s`) : job.status;
  document.title = `${job.status === "succeeded" ? "✓" : "✗"} ${what} · ${TITLE}`;
  if (document.hidden && "Notification" in window && Notification.permission === "granted") {
    try { new Notification(`pdimpact job ${job.id} ${job.status}`, { body: what, tag: job.id }); } catch { /* not offered here */ }
  }
}

async function openJob(id) {
  if (source) { source.close(); source = null; }
  current = id;
  setCurrent(id);
  view("job");
  resetJob(id);
  $("rerun").hidden = true;
  const priced = estimates.get(id);
  $("job-estimate").hidden = !priced;
  if (priced) $("job-estimate").textContent = `Estimate before it ran: ${estimateText(priced)}`;
  let job;
  try { job = await getJSON(`/jobs/${id}`); }
  catch (e) {
    if (current !== id) return;
    $("job-error").textContent = e instanceof Problem ? problemText(e.body) : String(e);
    $("job-error").hidden = false;
    return;
  }
  if (current !== id) return;
  scene = job.scene ? { scene: job.scene, preset: job.preset, members: (job.ensemble_members || []).length } : null;
  $("rerun").hidden = !scene;
  showScene(job);
  update(job);
  if (job.status !== "queued" && job.status !== "running") return;
  source = new EventSource(`/jobs/${id}/events`);
  const onEvent = (e) => { const j = JSON.parse(e.data); if (j && j.id === current) update(j); };
  source.addEventListener("progress", onEvent);
  source.addEventListener("end", (e) => {
    onEvent(e);
    const j = JSON.parse(e.data);
    if (j && j.id === current) tellEnd(j);
    source.close(); source = null; refresh();
  });
}

function route() {
  const h = location.hash;
  if (h && !h.startsWith("#/")) return;  // an anchor in the page (#recent, #content): not a route
  let m;
  if ((m = h.match(/^#\/jobs\/([0-9a-f]{1,64})$/))) { stopSweep(); openJob(m[1]); return; }
  if (source) { source.close(); source = null; }
  current = null;
  if (h.startsWith("#/sweeps")) {
    setCurrent(null);
    if ((m = h.match(/^#\/sweeps\/compare\/([0-9a-f,]{1,200})$/))) { view("sweep-compare"); showSweepCompare(m[1].split(",").filter(Boolean)); return; }
    if ((m = h.match(/^#\/sweeps\/([0-9a-f]{1,64})$/))) { view("sweep"); openSweep(m[1]); return; }
    view("sweeps");
    showSweepForm();
    return;
  }
  stopSweep();
  if ((m = h.match(/^#\/compare\/([0-9a-f,]{1,2000})$/))) {
    const ids = m[1].split(",").filter(Boolean);
    setCurrent(null, ids);
    view("compare");
    showCompare(ids);
    return;
  }
  setCurrent(null);
  view("new");
}

async function submit(body) {
  const r = await write("/jobs", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
  const data = await r.json().catch(() => ({ status: r.status, title: "No JSON answer" }));
  if (!r.ok) { showErrors(data); return; }
  // asked once, on the user's own click: a notification when a job ends in a background tab
  if ("Notification" in window && Notification.permission === "default") {
    const asked = Notification.requestPermission();
    if (asked && asked.catch) asked.catch(() => {});
  }
  if (data.estimate) estimates.set(data.id, data.estimate);
  location.hash = `#/jobs/${data.id}`;
  refresh();
}

$("cancel").addEventListener("click", async () => {
  if (!current) return;
  $("cancel").disabled = true;
  const r = await write(`/jobs/${current}/cancel`, { method: "POST" });
  if (!r.ok) {
    $("job-error").textContent = problemText(await r.json().catch(() => null));
    $("job-error").hidden = false;
    $("cancel").disabled = false;
  }
  refresh();
});
$("copy-curl").addEventListener("click", async () => {
  const text = $("curl").textContent;
  try { await navigator.clipboard.writeText(text); $("copy-curl").textContent = "Copied"; }
  catch { getSelection().selectAllChildren($("curl")); $("copy-curl").textContent = "Selected: press Ctrl+C"; }
  setTimeout(() => { $("copy-curl").textContent = "Copy"; }, 2500);
});
$("forget-token").addEventListener("click", forgetToken);
$("rerun").addEventListener("click", async () => {
  if (!scene) return;
  await formReady;  // a reload on a job builds the form meanwhile
  fill(scene.scene, scene.preset);  // the form then sends what differs from that preset
  $("f-ensemble").value = scene.members || 1;
  location.hash = "#/";
  $("new-title").scrollIntoView();
});

// an old-style link ?job=ID becomes the route
const legacy = new URLSearchParams(location.search).get("job");
if (legacy && !location.hash) history.replaceState(null, "", `/#/jobs/${legacy}`);
window.addEventListener("hashchange", route);
showTokenState();
initJobs();
route();
const formReady = initForm(submit).catch((e) => {
  $("form-fields").textContent = `The scene fields could not be loaded: ${problemText(e.body || { status: "?", detail: String(e) })}`;
});
