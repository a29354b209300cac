// The job view: state while it runs; once it succeeded the outcome and v_r in large type, the
// velocity history and the energy ledger as plots, damage snapshots on a slider, downloads and the
// curl line for v_r. An ensemble shows its members' spread instead of fields of its own.
import { getJSON } from "./api.js";
import { $, ACTIVE, axis, duration, el, fixed, isNum, ms, short, timeLeft, us } from "./fmt.js";
import { plot, strip } from "./plot.js";

// the ledger's terms are the served ones (GET /jobs/{id}/velocity: energies, in the engine's order, and
// their labels), bottom to top of the stacked plot; a term's colour (lab.css --e0..--e5) is by its place
// in that order, the figures' colours (service.results.render.LEDGER_STYLE)
const dark = () => window.matchMedia && window.matchMedia("(prefers-color-scheme: dark)").matches;

let drawn = null;  // id of the job whose result is on show (an end event after a reload draws it once)
let live = { id: null, at: 0, busy: false };  // the running job's v(t): whose, when last asked, a request out
const LIVE_EVERY_MS = 1000;
let openapi = null;

// figure routes other versions of the service may add; linked only where /openapi.json lists them
const FIGURES = [["/jobs/{job_id}/velocity.svg", "velocity.svg"], ["/jobs/{job_id}/energy.svg", "energy.svg"],
                 ["/jobs/{job_id}/energy.png", "energy.png"]];

export function resetJob(id) {
  drawn = null;
  $("job-id").textContent = id;
  $("job-status").textContent = "";
  $("job-scene").textContent = "";
  $("job-label").hidden = true;
  $("result").hidden = true;
  $("running").hidden = true;
  $("job-error").hidden = true;
  $("live-plot").hidden = true;
  $("live-plot").replaceChildren();
  live = { id, at: 0, busy: false };
}

// v(t) as the run goes (GET /jobs/{id}/live, written with the worker's heartbeat), at most once a second
async function showLive(job) {
  const now = Date.now();
  if (live.busy || live.id !== job.id || now - live.at < LIVE_EVERY_MS) return;
  live.busy = true; live.at = now;
  try {
    const h = await getJSON(`/jobs/${job.id}/live`);
    if (live.id !== job.id || !ACTIVE.has(h.status) || h.time.length < 2) return;
    $("live-plot").hidden = false;
    plot($("live-plot"), {
      series: [{ label: "velocity so far", x: h.time, y: h.velocity }], xScale: 1e6, xLabel: axis(h, "time", "µs"),
      yLabel: axis(h, "velocity"), readout: velocityReadout,
      label: `Projectile velocity so far: ${ms(h.velocity[h.velocity.length - 1])} at ${us(h.time[h.time.length - 1])}`,
    });
  } catch { /* the next progress event asks again */ } finally { live.busy = false; }
}

export function showScene(job) {
  const s = job.scene || {}, p = s.projectile || {}, n = s.numerics || {};
  const parts = [p.nose && `${p.nose} nose`, isNum(p.impact_velocity) && `${p.impact_velocity} m/s`,
                 isNum(p.mass) && `${short(p.mass)} kg`, s.plate && `${short(s.plate.thickness * 1e3)} mm sheet`,
                 job.preset && `preset ${job.preset}`, isNum(n.dx) && `dx ${short(n.dx * 1e3)} mm`];
  $("job-scene").textContent = parts.filter(Boolean).join(" · ");
  $("job-label").textContent = job.label || "";
  $("job-label").hidden = !job.label;
}

function runningText(job) {
  if (job.status === "queued") return "Waiting in the queue" + (job.waiting_for ? `: ${job.waiting_for}` : ".");
  const left = timeLeft(job);
  const cap = job.end_time ? ` (at most ${us(job.end_time, 0)})` : "";
  // the engine's progress is against the run's expected end (refined as it runs), not the cap
  return `${Math.round((job.progress || 0) * 100)} % of the expected end · ${us(job.simulated_time)} simulated${cap} · `
         + (left === null ? "estimating the time left" : `about ${duration(left)} left`)
         + (job.cancel_requested ? " · cancel requested" : "");
}

export function update(job) {
  const st = $("job-status");
  st.textContent = job.status + (job.cached ? " (cached)" : "");
  st.className = "status " + job.status;
  const active = ACTIVE.has(job.status);
  $("running").hidden = !active;  // a finished job shows what it gave, never a running count
  if (active) {
    $("job-progress").value = job.progress || 0;
    $("job-time").textContent = runningText(job);
    $("cancel").disabled = !!job.cancel_requested;
    if (job.status === "running" && !job.ensemble_members) showLive(job);
  } else {
    $("live-plot").hidden = true;
  }
  const err = $("job-error");
  if (job.error) err.textContent = `${job.error.title || "Failed"} (${job.error.status || "?"}): ${job.error.detail || ""}`;
  else if (job.status === "cancelled") err.textContent = `Cancelled after ${us(job.simulated_time)} of simulated time; no result.`;
  err.hidden = !(job.error || job.status === "cancelled");
  if (job.status === "succeeded" && job.result && drawn !== job.id) {
    drawn = job.id;
    showResult(job).catch((e) => {  // a result file gone or corrupt (410): say so where the figures would be
      $("job-error").textContent = `The result cannot be shown: ${e.body ? `${e.body.title} (${e.body.status}): ${e.body.detail || ""}` : e}`;
      $("job-error").hidden = false;
    });
  }
}

function verdict(r) {
  const u = r.residual_velocity_uncertainty;
  $("outcome").textContent = r.decided ? r.outcome.toUpperCase() : "UNDECIDED";
  $("outcome").className = "outcome " + (r.decided ? r.outcome : "undecided");
  $("headline").textContent = r.decided
    ? `v_r = ${fixed(r.residual_velocity, 2)}${isNum(u) ? ` ± ${fixed(u, 2)}` : ""} m/s`
    : `v_r ≤ ${fixed(r.residual_velocity, 2)} m/s (provisional: the speed at the cap, an upper bound)`;
  $("headline").className = r.decided ? "headline" : "headline undecided";
  $("decided-note").textContent = r.decided
    ? `Decided at ${us(r.decided_time)} of simulated time, where the run stopped; impact at ${ms(r.impact_velocity)}, `
      + `velocity drop ${ms(r.velocity_drop)}. Uncertainty: ${r.uncertainty_method || "none"}.`
    : `The run reached its cap of ${us(r.simulated_time, 0)} before the outcome was settled: `
      + "give it a longer numerics.max_time, or read the speed as an upper bound.";
}

function summaryRows(r) {
  const d = r.discretisation || {};
  const rows = [
    ["outcome", r.outcome + (r.decided ? ` (decided at ${us(r.decided_time)})` : " (UNDECIDED: the run hit its cap)")],
    ["residual velocity", `${fixed(r.residual_velocity, 2)} m/s` + (r.decided ? "" : " (provisional)")],
    ["uncertainty", isNum(r.residual_velocity_uncertainty) ? `± ${fixed(r.residual_velocity_uncertainty, 2)} m/s` : "none"],
    ["how", r.uncertainty_method],
    ["velocity drop", ms(r.velocity_drop)],
    ["impact velocity", ms(r.impact_velocity)], ["nose", r.nose], ["preset", r.preset],
    ["contact", `${us(r.first_contact_time)} to ${us(r.last_contact_time)}`],
    ["simulated time", us(r.simulated_time)],
  ];
  if (isNum(d.dx)) {
    rows.push(["discretisation", `dx ${short(d.dx * 1e3)} mm, horizon ${short(d.horizon * 1e3)} mm (${fixed(d.horizon_factor, 2)} dx), `
                                 + `${d.family} family, ${d.precision}`]);
  }
  rows.push(["points / bonds", `${r.n_points.toLocaleString("en")} / ${r.n_bonds.toLocaleString("en")}`],
            ["steps", `${r.n_steps.toLocaleString("en")} of ${fixed(r.dt * 1e9, 2)} ns`],
            ["energy balance error", `${r.energy_balance_error.toExponential(2)} (worst ${r.energy_balance_error_max.toExponential(2)})`],
            ["max damage", fixed(r.max_damage, 2)], ["wall time", `${fixed(r.wall_time_s, 2)} s`], ["scene hash", r.scene_hash]);
  if (isNum(r.rebound_velocity)) rows.splice(2, 0, ["speed at the end", `${ms(r.rebound_velocity)} (negative: moving back)`]);
  if (r.outcome_confidence === "low") rows.splice(1, 0, ["outcome confidence", r.ensemble ? "LOW: outcome uncertain, more members narrow it"
                                                                                             : "LOW: outcome uncertain, run an ensemble"]);
  if (r.outcome_confidence === "unchecked") rows.splice(1, 0, ["outcome confidence",
    "UNCHECKED: not checked against the ballistic limit for this scene (see warnings); near the limit, run an ensemble"]);
  if (r.ensemble) {
    const e = r.ensemble;
    rows.splice(5, 0, ["ensemble", `${e.members} lattice registrations, ${e.perforated_members} perforated `
                                   + `(probability ${fixed(e.perforation_probability, 2)}, 95 % interval `
                                   + `${fixed(e.perforation_interval[0], 2)} to ${fixed(e.perforation_interval[1], 2)})`
                                   + (e.perforated_members ? `; perforated members: mean ${ms(e.mean)}, `
                                      + (isNum(e.std) ? `std ${ms(e.std)}, ` : "one member: no spread, ")
                                      + `range ${fixed(e.min, 2)} to ${ms(e.max)}` : "")]);
  }
  return rows;
}

async function showResult(job) {
  const r = job.result;
  verdict(r);
  $("summary").replaceChildren(...summaryRows(r).map(([k, v]) => el("tr", {}, el("th", { scope: "row", text: k }), el("td", { text: v }))));
  const warn = r.warnings || [];
  $("warnings").textContent = warn.join("\n");
  $("warnings").hidden = !warn.length;
  $("curl").textContent = `curl -s -H 'Accept: text/plain' ${location.origin}/jobs/${job.id}/residual-velocity`;
  $("result").hidden = false;
  $("ensemble-view").hidden = !r.ensemble;
  $("fields").hidden = !!r.ensemble;
  if (r.ensemble) { await showEnsemble(job); return; }
  await Promise.all([showHistory(job), showSnapshots(job), showDownloads(job)]);
}

const velocityReadout = (hits, t) => `t = ${us(t, 2)} · ` + hits.map((h) => `${h.label} ${fixed(h.y, 2)} m/s`
                                                                + (h.ended ? " (ended)" : "")).join(" · ");

async function showHistory(job) {
  const h = await getJSON(`/jobs/${job.id}/velocity`);
  if (drawn !== job.id) return;  // another job was opened meanwhile
  const r = job.result;
  const markers = isNum(r.decided_time) ? [{ x: r.decided_time, label: `decided at ${us(r.decided_time)}` }] : [];
  // the velocity axis fits the data (a 9 m/s drop is not a flat line); the contact force on the right, in kN,
  // as the PNG has it
  plot($("velocity-plot"), {
    series: [{ label: "velocity", x: h.time, y: h.velocity }], xScale: 1e6, xLabel: axis(h, "time", "µs"),
    yLabel: axis(h, "velocity"), markers,
    right: { label: h.labels.contact_force, x: h.time, y: h.contact_force.map((f) => f / 1e3),
             yLabel: axis(h, "contact_force", "kN"), unit: "kN" },
    readout: (hits, t, force) => velocityReadout(hits, t)
                                 + (force === undefined ? "" : ` · ${h.labels.contact_force} ${fixed(force, 2)} kN`),
    label: `Projectile velocity against time: ${ms(h.velocity[0])} at impact, ${ms(h.velocity[h.velocity.length - 1])} at ${us(h.time[h.time.length - 1])}`
           + (markers.length ? `; the outcome was decided at ${us(r.decided_time)}` : "; undecided"),
  });
  const drawEnergy = () => energyPlot(h, markers);
  $("energy-projectile").onchange = drawEnergy;
  drawEnergy();
}

// the ledger stacked; without the projectile's kinetic energy the sheet's share fills the plot
function energyPlot(h, markers) {
  const withProjectile = $("energy-projectile").checked;
  const all = Object.keys(h.energies || {}), unit = h.units.energies;
  const terms = all.filter((k) => withProjectile || k !== "ke_projectile");
  plot($("energy-plot"), {
    series: terms.map((k) => ({ label: h.labels[k] || k, x: h.time, y: h.energies[k], colour: all.indexOf(k) })),
    stacked: true, xScale: 1e6,
    xLabel: axis(h, "time", "µs"), yLabel: `energy (${unit})`, markers,
    readout: (hits, t) => `t = ${us(t, 2)} · ` + hits.map((x) => `${x.label} ${fixed(x.y, 2)} ${unit}`).join(" · ")
                       + ` · sum ${fixed(hits.reduce((a, x) => a + x.y, 0), 2)} ${unit}`,
    label: "Energy ledger against time, stacked: " + terms.map((k) => h.labels[k] || k).join(", ")
           + `; the top is the total, in ${unit}`,
  });
}

async function showSnapshots(job) {
  const s = await getJSON(`/jobs/${job.id}/snapshots`);
  if (drawn !== job.id) return;
  const snaps = s.snapshots, slider = $("snapshot-slider"), img = $("snapshot-png");
  // the figures in the page's scheme; the next one is loaded off-screen and swapped in whole, so the
  // frame never empties or jumps while the slider moves
  const scheme = dark() ? "?scheme=dark" : "";
  let wanted = null;
  slider.max = Math.max(0, snaps.length - 1);
  slider.disabled = snaps.length < 2;
  const showK = (k) => {
    const t = snaps[k];
    const text = `${k + 1} of ${snaps.length}: t = ${us(t.time)}`;
    $("snapshot-label").textContent = text;
    slider.setAttribute("aria-valuetext", text);
    img.alt = `Damage at t = ${us(t.time)}: top view and section through the impact axis, damage 0 to 1`;
    const src = t.png + scheme;
    wanted = src;
    const next = new Image();
    next.onload = () => { if (wanted === src) img.src = src; };
    next.src = src;
    if (!img.getAttribute("src")) img.src = src;
    // this snapshot's figure files (an SVG where the service offers one)
    $("snapshot-files").replaceChildren("This snapshot: ", el("a", { href: t.png, download: `${job.id}-snapshot-${k}.png`, text: "PNG" }),
                                        ...(t.svg ? [" · ", el("a", { href: t.svg, download: `${job.id}-snapshot-${k}.svg`, text: "SVG" })] : []));
  };
  slider.oninput = () => showK(Number(slider.value));
  slider.value = snaps.length - 1;
  if (snaps.length) showK(snaps.length - 1);
}

async function showDownloads(job) {
  const base = `/jobs/${job.id}`;
  const links = [[`${base}/result.h5`, "result.h5", "fields, HDF5"], [`${base}/result.xdmf`, "result.xdmf", "open with result.h5 in ParaView"],
                 [`${base}/history.csv`, "history.csv", "every history column, units in the header"],
                 [`${base}/velocity`, "velocity JSON", "time series"], [`${base}/velocity.png`, "velocity.png", "figure"]];
  openapi ||= getJSON("/openapi.json").catch(() => ({ paths: {} }));
  const paths = (await openapi).paths || {};
  for (const [route, name] of FIGURES) if (route in paths) links.push([route.replace("{job_id}", job.id), name, "figure"]);
  $("downloads").replaceChildren(...links.map(([href, name, what]) =>
    el("li", {}, el("a", { href, download: name.includes(" ") ? null : `${job.id}-${name}`, text: name }), ` (${what})`)));
}

async function showEnsemble(job) {
  const r = job.result, e = r.ensemble;
  strip($("spread-plot"), { values: e.residual_velocity, mean: e.mean ?? 0, std: e.std ?? 0, unit: "m/s",
                            label: `Residual velocity of ${e.members} members (${e.perforated_members} perforated`
                                   + (e.perforated_members ? `; mean of those ${ms(e.mean)}, `
                                      + (isNum(e.std) ? `std ${ms(e.std)}, ` : "")
                                      + `from ${ms(e.min)} to ${ms(e.max)})` : ")") });
  $("members").replaceChildren("Members: ", ...(job.ensemble_members || []).flatMap((m, k) => [
    el("a", { href: `#/jobs/${m.id}`, text: `${k + 1}: ${isNum(m.residual_velocity) ? ms(m.residual_velocity) : m.status}` }), " "]));
  const members = job.ensemble_members || [];
  const hist = await Promise.all(members.map((m) => getJSON(`/jobs/${m.id}/velocity`).catch(() => null)));
  if (drawn !== job.id) return;
  const any = hist.find(Boolean);  // the axes' labels and units, as served
  plot($("members-plot"), {
    series: hist.map((h, k) => h && { label: `member ${k + 1}`, x: h.time, y: h.velocity }).filter(Boolean),
    xScale: 1e6, xLabel: any ? axis(any, "time", "µs") : "", yLabel: any ? axis(any, "velocity") : "", yZero: true,
    readout: velocityReadout,
    label: `Projectile velocity of each of the ${members.length} members against time`,
  });
}
