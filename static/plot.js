// Hand-written SVG plots (no library): lines or stacked areas against time, a cursor that follows
// the pointer or the arrow keys with a read-out of the values, vertical markers (the decided time).
// A plot fits the width of its box and is drawn again when that changes; colours come from lab.css.
import { el, short } from "./fmt.js";

const NS = "http://www.w3.org/2000/svg";
const M = { left: 62, right: 14, top: 14, bottom: 42 };  // margins, px: room for the tick labels

function svgEl(tag, attrs = {}, text) {
  const e = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

// round tick values covering [lo, hi], about n of them
export function ticks(lo, hi, n = 6) {
  if (!(hi > lo)) { const d = Math.abs(lo) || 1; lo -= d / 2; hi += d / 2; }
  const raw = (hi - lo) / n, mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw);
  const out = [];
  for (let v = Math.floor(lo / step) * step; v <= hi + step * 0.999; v += step) out.push(Number(v.toPrecision(12)));
  return out;
}

// index of the sample of xs (ascending) nearest to x
export function nearest(xs, x) {
  let lo = 0, hi = xs.length - 1;
  while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (xs[mid] < x) lo = mid; else hi = mid; }
  return Math.abs(xs[hi] - x) < Math.abs(xs[lo] - x) ? hi : lo;
}

/**
 * plot(box, spec): draw into box (an element) and keep it drawn.
 * spec.series: [{label, x: [s], y: [...], colour (index, optional)}]; spec.stacked: areas summed bottom to top;
 * spec.xScale: factor for the x tick labels (1e6: s shown as µs); spec.xLabel, spec.yLabel;
 * spec.markers: [{x, label}]; spec.readout(hits, x, right): text for the cursor at x, hits [{label, x, y, i, ended}],
 * right: the right-axis series' value there; spec.right: {label, x, y, yLabel} a series on an axis of its own on
 * the right (the contact force beside the velocity); spec.yZero: the y axis reaches 0;
 * spec.label: what the plot shows, for screen readers.
 */
export function plot(box, spec) {
  const xScale = spec.xScale || 1;
  const right = spec.right && spec.right.x.length ? spec.right : null;
  const mr = right ? 58 : M.right;  // room for the right axis' tick labels
  const series = spec.series.filter((s) => s.x.length > 0);
  const legend = el("ul", { class: "legend" });
  const colour = (s, k) => (s.colour === undefined ? k : s.colour);  // a series may keep its colour across plots
  series.forEach((s, k) => legend.append(el("li", {}, el("span", { class: `sw ${spec.stacked ? "a" : "s"}${colour(s, k)}` }), s.label)));
  if (right) legend.append(el("li", {}, el("span", { class: "sw force-sw" }), right.label));
  for (const m of spec.markers || []) legend.append(el("li", {}, el("span", { class: "sw marker-sw" }), m.label));
  const readout = el("p", { class: "readout", "aria-live": "polite" },
                     "Point at the plot, or focus it and use the arrow keys, to read the values.");
  const holder = el("div", { class: "svg-holder" });
  box.replaceChildren(holder, legend, readout);
  if (!series.length) { holder.textContent = "No data."; return; }

  // cumulative tops for a stacked plot (all series share x)
  const tops = [];
  if (spec.stacked) {
    let acc = series[0].y.map(() => 0);
    for (const s of series) { acc = acc.map((a, i) => a + s.y[i]); tops.push(acc); }
  }
  const xs = series.flatMap((s) => [s.x[0], s.x[s.x.length - 1]]);
  const ys = spec.stacked ? tops.flat().concat([0]) : series.flatMap((s) => s.y).concat(spec.yZero ? [0] : []);
  // x spans the data exactly (a run ends where it was decided); y ends on round ticks
  const [x0, x1] = [Math.min(...xs), Math.max(...xs)];
  const xt = ticks(x0, x1).filter((t) => t >= x0 - 1e-12 * Math.abs(x1) && t <= x1 * (1 + 1e-12));
  const yt = ticks(Math.min(...ys), Math.max(...ys), 5);
  const [y0, y1] = [yt[0], yt[yt.length - 1]];
  const rt = right ? ticks(Math.min(0, ...right.y), Math.max(...right.y), 5) : [];
  const [r0, r1] = right ? [rt[0], rt[rt.length - 1]] : [0, 1];
  // the cursor steps along the series that reaches furthest (compared runs end at different times)
  const ref = series.reduce((a, s) => (s.x[s.x.length - 1] > a.x[a.x.length - 1] ? s : a), series[0]);
  let cursor = null;  // index into ref.x of the sample under the cursor
  let width = 0;

  function draw() {
    width = Math.max(260, holder.clientWidth || 600);
    const height = Math.round(Math.min(360, Math.max(220, width * 0.5)));
    const pw = width - M.left - mr, ph = height - M.top - M.bottom;
    const px = (x) => M.left + ((x - x0) / (x1 - x0)) * pw;
    const py = (y) => M.top + (1 - (y - y0) / (y1 - y0)) * ph;
    const svg = svgEl("svg", { width, height, viewBox: `0 0 ${width} ${height}`, role: "img", tabindex: "0",
                                "aria-label": spec.label, class: "chart" });
    svg.dataset.x0 = x0; svg.dataset.x1 = x1; svg.dataset.y0 = y0; svg.dataset.y1 = y1;
    if (right) {
      const pr = (y) => M.top + (1 - (y - r0) / (r1 - r0)) * ph;
      for (const t of rt) svg.append(svgEl("text", { class: "tick right", x: M.left + pw + 6, y: pr(t) + 4, "text-anchor": "start" }, short(t)));
      svg.append(svgEl("text", { class: "axis-label", x: 0, y: 0, "text-anchor": "middle",
                                 transform: `translate(${width - 8} ${M.top + ph / 2}) rotate(90)` }, right.yLabel));
      const d = right.x.map((x, i) => `${i ? "L" : "M"}${px(x).toFixed(1)},${pr(right.y[i]).toFixed(1)}`).join("");
      svg.append(svgEl("path", { class: "force", d }));
    }
    for (const t of yt) {
      svg.append(svgEl("line", { class: "grid", x1: M.left, x2: M.left + pw, y1: py(t), y2: py(t) }));
      svg.append(svgEl("text", { class: "tick", x: M.left - 6, y: py(t) + 4, "text-anchor": "end" }, short(t)));
    }
    const everyOther = pw / xt.length < 44;  // narrow: label every second tick
    xt.forEach((t, j) => {
      svg.append(svgEl("line", { class: "grid", x1: px(t), x2: px(t), y1: M.top, y2: M.top + ph }));
      if (!everyOther || j % 2 === 0) {
        svg.append(svgEl("text", { class: "tick", x: px(t), y: M.top + ph + 16, "text-anchor": "middle" }, short(t * xScale)));
      }
    });
    svg.append(svgEl("text", { class: "axis-label", x: M.left + pw / 2, y: height - 6, "text-anchor": "middle" }, spec.xLabel));
    svg.append(svgEl("text", { class: "axis-label", x: 0, y: 0, "text-anchor": "middle",
                               transform: `translate(14 ${M.top + ph / 2}) rotate(-90)` }, spec.yLabel));
    series.forEach((s, k) => {
      if (spec.stacked) {
        const lower = k ? tops[k - 1] : s.x.map(() => 0);
        const up = s.x.map((x, i) => `${px(x).toFixed(1)},${py(tops[k][i]).toFixed(1)}`);
        const down = s.x.map((x, i) => `${px(x).toFixed(1)},${py(lower[i]).toFixed(1)}`).reverse();
        svg.append(svgEl("polygon", { class: `area a${colour(s, k)}`, points: up.concat(down).join(" ") }));
      } else {
        const d = s.x.map((x, i) => `${i ? "L" : "M"}${px(x).toFixed(1)},${py(s.y[i]).toFixed(1)}`).join("");
        svg.append(svgEl("path", { class: `line s${colour(s, k)}`, d }));
      }
    });
    for (const m of spec.markers || []) {
      if (!(m.x >= x0 && m.x <= x1)) continue;
      const line = svgEl("line", { class: "marker", x1: px(m.x), x2: px(m.x), y1: M.top, y2: M.top + ph });
      line.dataset.x = m.x;
      svg.append(line);
      const right = px(m.x) > M.left + pw * 0.7;
      svg.append(svgEl("text", { class: "marker-label", x: px(m.x) + (right ? -4 : 4), y: M.top + 12,
                                 "text-anchor": right ? "end" : "start" }, m.label));
    }
    const cur = svgEl("g", { class: "cursor", visibility: "hidden" });
    cur.append(svgEl("line", { x1: 0, x2: 0, y1: M.top, y2: M.top + ph }));
    const dots = series.map((s, k) => svgEl("circle", { r: 3.5, class: `dot s${colour(s, k)}` }));
    cur.append(...dots);
    svg.append(cur);

    const show = (x) => {
      const hits = series.map((s, k) => {
        const i = nearest(s.x, x);
        const y = spec.stacked ? tops[k][i] : s.y[i];
        dots[k].setAttribute("cx", px(s.x[i])); dots[k].setAttribute("cy", py(y));
        // ended: the cursor is past this series' last sample (the value shown is its last one)
        return { label: s.label, x: s.x[i], y: s.y[i], i, ended: i === s.x.length - 1 && x > s.x[i] };
      });
      const at = px(x);
      cur.querySelector("line").setAttribute("x1", at); cur.querySelector("line").setAttribute("x2", at);
      cur.setAttribute("visibility", "visible");
      readout.textContent = spec.readout(hits, x, right ? right.y[nearest(right.x, x)] : undefined);
    };
    const fromPointer = (ev) => {
      const r = svg.getBoundingClientRect();
      const x = x0 + ((ev.clientX - r.left - M.left) / pw) * (x1 - x0);
      cursor = nearest(ref.x, Math.min(x1, Math.max(x0, x)));
      show(ref.x[cursor]);
    };
    svg.addEventListener("pointermove", fromPointer);
    svg.addEventListener("pointerdown", fromPointer);
    svg.addEventListener("keydown", (ev) => {
      const n = ref.x.length, step = ev.shiftKey ? 10 : 1;
      const moves = { ArrowRight: step, ArrowLeft: -step, Home: -n, End: n };
      if (!(ev.key in moves)) return;
      ev.preventDefault();
      cursor = Math.min(n - 1, Math.max(0, (cursor === null ? -1 : cursor) + moves[ev.key]));
      show(ref.x[cursor]);
    });
    if (cursor !== null) show(ref.x[cursor]);
    holder.replaceChildren(svg);
  }

  draw();
  if (box.resizeObserver) box.resizeObserver.disconnect();  // the box's earlier plot is gone
  box.resizeObserver = new ResizeObserver(() => { if (Math.max(260, holder.clientWidth) !== width) draw(); });
  box.resizeObserver.observe(holder);
}

/** A strip of values on one axis (an ensemble's members), with the mean and a band of ± one std. */
export function strip(box, { values, mean, std, unit, label }) {
  const holder = el("div", { class: "svg-holder" });
  box.replaceChildren(holder);
  const lo = Math.min(...values, mean - std), hi = Math.max(...values, mean + std);
  const xt = ticks(lo, hi, 5);
  const [x0, x1] = [xt[0], xt[xt.length - 1]];
  const width = Math.max(260, holder.clientWidth || 600), height = 96;
  const pw = width - M.left - M.right;
  const px = (x) => M.left + ((x - x0) / (x1 - x0)) * pw;
  const svg = svgEl("svg", { width, height, viewBox: `0 0 ${width} ${height}`, role: "img", "aria-label": label, class: "chart" });
  svg.append(svgEl("rect", { class: "band", x: px(mean - std), y: 14, width: Math.max(1, px(mean + std) - px(mean - std)), height: 34 }));
  svg.append(svgEl("line", { class: "marker", x1: px(mean), x2: px(mean), y1: 10, y2: 52 }));
  values.forEach((v, k) => {
    const dot = svgEl("circle", { class: "dot s0 member", cx: px(v), cy: 31 + ((k % 3) - 1) * 7, r: 5 });
    dot.append(svgEl("title", {}, `member ${k + 1}: ${short(v)} ${unit}`));
    svg.append(dot);
  });
  for (const t of xt) svg.append(svgEl("text", { class: "tick", x: px(t), y: 68, "text-anchor": "middle" }, short(t)));
  svg.append(svgEl("text", { class: "axis-label", x: M.left + pw / 2, y: 90, "text-anchor": "middle" }, `residual velocity (${unit})`));
  holder.append(svg);
}
