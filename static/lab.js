// pdimpact lab page: submit a job, follow it over Server-Sent Events, show the result figures.
"use strict";
const $ = (id) => document.getElementById(id);
let source = null;   // the EventSource of the job on show
let current = null;  // its id

function problemText(p) {
  if (!p) return "";
  return `${p.title || "Error"} (${p.status}): ${p.detail || ""}`;
}

async function submitJob(ev) {
  ev.preventDefault();
  const f = ev.target, err = $("form-error");
  err.hidden = true;
  let body = { nose: f.nose.value, impact_velocity: Number(f.impact_velocity.value), preset: f.preset.value };
  if (f.overrides.value.trim()) {
    try { body = { ...body, ...JSON.parse(f.overrides.value) }; }
    catch (e) { err.textContent = `Overrides are not valid JSON: ${e.message}`; err.hidden = false; return; }
  }
  const r = await fetch("/jobs", { method: "POST", headers: { "Content-Type": "application/json" },
                                    body: JSON.stringify(body) });
  const data = await r.json();
  if (!r.ok) { err.textContent = problemText(data); err.hidden = false; return; }
  show(data.id);
  loadJobs();
}

function show(id) {
  if (source) source.close();
  current = id;
  $("job").hidden = false;
  $("result").hidden = true;
  $("job-error").hidden = true;
  $("job-id").textContent = id;
  source = new EventSource(`/jobs/${id}/events`);
  const onEvent = (e) => { const job = JSON.parse(e.data); if (job) update(job); };
  source.addEventListener("progress", onEvent);
  source.addEventListener("end", (e) => { onEvent(e); source.close(); loadJobs(); });
}

function update(job) {
  if (job.id !== current) return;
  const st = $("job-status");
  st.textContent = job.status + (job.cached ? " (cached)" : "");
  st.className = "status " + job.status;
  $("job-progress").value = job.progress;
  $("job-time").textContent = `${(job.simulated_time * 1e6).toFixed(1)} of ${(job.end_time * 1e6).toFixed(0)} us simulated`;
  $("cancel").hidden = !(job.status === "queued" || job.status === "running");
  if (job.error) { $("job-error").textContent = problemText(job.error); $("job-error").hidden = false; }
  if (job.status === "succeeded") showResult(job);
}

async function showResult(job) {
  const base = `/jobs/${job.id}`, r = job.result;
  const rows = [
    ["outcome", r.outcome], ["residual velocity", `${r.residual_velocity.toFixed(2)} m/s`],
    ["impact velocity", `${r.impact_velocity} m/s`], ["nose", r.nose], ["preset", r.preset],
    ["points / bonds", `${r.n_points.toLocaleString()} / ${r.n_bonds.toLocaleString()}`],
    ["steps", `${r.n_steps.toLocaleString()} of ${(r.dt * 1e9).toFixed(2)} ns`],
    ["energy balance error", r.energy_balance_error.toExponential(2)], ["max damage", r.max_damage.toFixed(2)],
    ["wall time", `${r.wall_time_s.toFixed(2)} s`], ["scene hash", r.scene_hash],
  ];
  $("summary").innerHTML = rows.map(([k, v]) => `<tr><th>${k}</th><td>${v}</td></tr>`).join("");
  $("dl-h5").href = `${base}/result.h5`;
  $("dl-xdmf").href = `${base}/result.xdmf`;
  $("dl-velocity").href = `${base}/velocity`;
  $("velocity-png").src = `${base}/velocity.png`;
  const snaps = await (await fetch(`${base}/snapshots`)).json();
  const box = $("snapshot-buttons");
  box.innerHTML = "";
  snaps.snapshots.forEach((s, i) => {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = `${(s.time * 1e6).toFixed(1)} us`;
    b.onclick = () => {
      $("snapshot-png").src = s.png;
      box.querySelectorAll("button").forEach((x) => x.classList.remove("active"));
      b.classList.add("active");
    };
    box.appendChild(b);
    if (i === snaps.snapshots.length - 1) b.onclick();
  });
  $("result").hidden = false;
}

async function loadJobs() {
  const data = await (await fetch("/jobs?limit=20")).json();
  const tbody = $("jobs").querySelector("tbody");
  tbody.innerHTML = "";
  for (const j of data.jobs) {
    const tr = document.createElement("tr");
    const r = j.result;
    const cells = [j.id, j.status + (j.cached ? " (cached)" : ""), j.nose, j.impact_velocity,
                   j.preset || "", r ? r.residual_velocity.toFixed(2) : "", j.created_at];
    cells.forEach((c) => { const td = document.createElement("td"); td.textContent = c; tr.appendChild(td); });
    tr.onclick = () => show(j.id);
    tbody.appendChild(tr);
  }
}

$("job-form").addEventListener("submit", submitJob);
$("refresh").addEventListener("click", loadJobs);
$("cancel").addEventListener("click", async () => {
  if (current) await fetch(`/jobs/${current}/cancel`, { method: "POST" });
});
loadJobs();
