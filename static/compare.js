// Several jobs' velocity histories on one plot (its time axis spans the compared runs, first sample
// to the last one of the longest), with each job's outcome and v_r in a table, downloadable as CSV.
import { getJSON, problemText } from "./api.js";
import { $, axis, el, fixed, isNum, us } from "./fmt.js";
import { plot } from "./plot.js";

let shown = "";  // the ids on show, so that a late answer for an older set is dropped

const label = (j) => (j.label ? `${j.label}: ` : "")
  + `${j.nose} ${j.impact_velocity} m/s ${j.preset || ""} (${j.id.slice(0, 6)})`.replace("  ", " ");

// a CSV field: quoted when it holds a comma, a quote or a line break
const csvField = (v) => (/[",\n\r]/.test(String(v)) ? `"${String(v).replace(/"/g, '""')}"` : String(v));

function csv(jobs) {
  const head = ["job_id", "label", "nose", "impact_velocity_m_s", "preset", "outcome", "decided", "residual_velocity_m_s",
                "uncertainty_m_s", "decided_time_s", "scene_hash"];
  const rows = jobs.map((j) => {
    const r = j.result;
    return [j.id, j.label || "", j.nose, j.impact_velocity, j.preset || "", r.outcome, r.decided, r.residual_velocity,
            isNum(r.residual_velocity_uncertainty) ? r.residual_velocity_uncertainty : "", isNum(r.decided_time) ? r.decided_time : "",
            j.scene_hash];
  });
  return [head, ...rows].map((row) => row.map(csvField).join(",")).join("\r\n") + "\r\n";
}

export async function showCompare(ids) {
  const key = ids.join(",");
  shown = key;
  $("compare-error").hidden = true;
  $("compare-csv").hidden = true;
  $("compare-plot").replaceChildren(el("p", { class: "muted", text: `Loading ${ids.length} jobs…` }));
  let jobs, hist;
  try {
    jobs = await Promise.all(ids.map((id) => getJSON(`/jobs/${id}`)));
    hist = await Promise.all(ids.map((id) => getJSON(`/jobs/${id}/velocity`)));
  } catch (e) {
    if (shown !== key) return;
    $("compare-error").textContent = `These jobs cannot be compared: ${problemText(e.body)}`;
    $("compare-error").hidden = false;
    $("compare-plot").replaceChildren();
    return;
  }
  if (shown !== key) return;
  plot($("compare-plot"), {
    series: jobs.map((j, k) => ({ label: label(j), x: hist[k].time, y: hist[k].velocity })),
    xScale: 1e6, xLabel: axis(hist[0], "time", "µs"), yLabel: axis(hist[0], "velocity"), yZero: true,
    readout: (hits, t) => `t = ${us(t, 2)} · ` + hits.map((h) => `${h.label}: ${fixed(h.y, 2)} m/s`
                                                          + (h.ended ? ` (its run ended at ${us(h.x)})` : "")).join(" · "),
    label: `Projectile velocity against time of ${jobs.length} jobs`,
  });
  const head = el("tr", {}, ...["job", "outcome", "v_r (m/s)", "± (m/s)", "decided at"].map((t) => el("th", { scope: "col", text: t })));
  $("compare-table").replaceChildren(head, ...jobs.map((j) => {
    const r = j.result;
    return el("tr", {}, el("td", {}, el("a", { href: `#/jobs/${j.id}`, text: label(j) })),
              el("td", { text: r.decided ? r.outcome : "UNDECIDED" }), el("td", { text: fixed(r.residual_velocity, 2) }),
              el("td", { text: isNum(r.residual_velocity_uncertainty) ? fixed(r.residual_velocity_uncertainty, 2) : "none" }),
              el("td", { text: r.decided ? us(r.decided_time) : "not decided" }));
  }));
  const link = $("compare-csv");
  if (link.href.startsWith("blob:")) URL.revokeObjectURL(link.href);
  link.href = URL.createObjectURL(new Blob([csv(jobs)], { type: "text/csv" }));
  link.download = `compare-${ids.map((id) => id.slice(0, 6)).join("-")}.csv`;
  link.hidden = false;
}
