// The EHA live view: reads /stream (server-sent events, one JSON sample per event; the
// fields are listed in docs/live.md) and draws the last WINDOW_S seconds of run time with
// uPlot, redrawing at most every REDRAW_MS. The number of points each plot draws is in its
// container's data-points attribute; the MOSFET states, the fault names and the counters are
// text in the page.
"use strict";

const WINDOW_S = 10;      // seconds of run time on screen
const REDRAW_MS = 50;     // 20 redraws a second at most
const MAX_LOG = 200;      // entries kept in each event list

const $ = (id) => document.getElementById(id);

// x (run time, s) first, then one array per series of every plot
const data = {
  x: [], sprung: [], unsprung: [], deflection_mm: [], force: [], digipot: [], supercap: [],
  v4: [], v9: [], gate_a: [], gate_b: [], fault: [],
};

const stepped = uPlot.paths.stepped({ align: 1 });
const PLOTS = [
  { id: "plot-acc", title: "Acceleration (measured)", series: [
      { label: "sprung x2'' (m/s\u00b2)", stroke: "#d62728", key: "sprung" },
      { label: "unsprung x1'' (m/s\u00b2)", stroke: "#1f77b4", key: "unsprung" }],
    axes: [{ label: "m/s\u00b2" }] },
  { id: "plot-deflection", title: "Suspension deflection x2 - x1 (measured)", series: [
      { label: "deflection (mm)", stroke: "#2ca02c", key: "deflection_mm" }], axes: [{ label: "mm" }] },
  { id: "plot-force", title: "Force command and digipot code", series: [
      { label: "force command (N)", stroke: "#9467bd", key: "force", scale: "n" },
      { label: "digipot code", stroke: "#8c564b", key: "digipot", scale: "code" }],
    axes: [{ label: "N", scale: "n" }, { label: "code", scale: "code", side: 1, grid: { show: false } }],
    scales: { code: { range: [0, 255] } } },
  { id: "plot-supercap", title: "Supercap voltage", series: [
      { label: "supercap (V)", stroke: "#ff7f0e", key: "supercap" },
      { label: "4 V: charge threshold", stroke: "#888", dash: [6, 4], key: "v4" },
      { label: "9 V: discharge threshold", stroke: "#444", dash: [6, 4], key: "v9" }], axes: [{ label: "V" }] },
  { id: "plot-mosfets", title: "MOSFET states (A: 0/1, B: 1.5/2.5)", series: [
      { label: "A (charge)", stroke: "#17becf", key: "gate_a", paths: stepped },
      { label: "B (discharge)", stroke: "#e377c2", key: "gate_b", paths: stepped }],
    axes: [{ label: "gate" }], scales: { y: { range: [-0.2, 2.7] } } },
  { id: "plot-fault", title: "Fault word (bits: see the list)", series: [
      { label: "fault word", stroke: "#b00", key: "fault", paths: stepped }], axes: [{ label: "word" }] },
];

function plotWidth() {
  const el = $("plots");
  const cols = Math.max(1, Math.floor(el.clientWidth / 560));
  return Math.max(320, Math.floor(el.clientWidth / cols) - 12);
}

function makePlot(spec) {
  const scales = Object.assign({ x: { time: false } }, spec.scales || {});
  const axes = [{ label: "run time (s)" }].concat(spec.axes.map((a) => Object.assign({ scale: "y" }, a)));
  const series = [{ label: "t (s)" }].concat(spec.series.map((s) => ({
    label: s.label, stroke: s.stroke, width: 1.2, dash: s.dash, paths: s.paths, scale: s.scale || "y",
    points: { show: false },
  })));
  const opts = { title: spec.title, width: plotWidth(), height: 200, scales, axes, series,
                 legend: { live: false }, cursor: { show: false } };
  const cols = [data.x].concat(spec.series.map((s) => data[s.key]));
  return { spec, el: $(spec.id), plot: new uPlot(opts, cols, $(spec.id)) };
}

const plots = PLOTS.map(makePlot);
let dirty = false;
let samples = 0;
let last = null;
const faultsSeen = {};

function onOff(v) { return v ? "on" : "off"; }

function logItem(list, text, attrs) {
  const li = document.createElement("li");
  li.textContent = text;
  for (const [k, v] of Object.entries(attrs)) li.dataset[k] = v;
  list.appendChild(li);
  while (list.children.length > MAX_LOG) list.removeChild(list.firstChild);
}

function push(s) {
  const x = s.run_t_s;
  data.x.push(x);
  data.sprung.push(s.sprung_acc_m_s2);
  data.unsprung.push(s.unsprung_acc_m_s2);
  data.deflection_mm.push(s.deflection_m === null ? null : 1000 * s.deflection_m);
  data.force.push(s.force_cmd_n);
  data.digipot.push(s.digipot_code);
  data.supercap.push(s.supercap_v);
  data.v4.push(4.0);
  data.v9.push(9.0);
  data.gate_a.push(s.gate_a);
  data.gate_b.push(1.5 + s.gate_b);
  data.fault.push(s.fault);
  let cut = 0;
  while (cut < data.x.length && data.x[cut] < x - WINDOW_S) cut++;
  if (cut > 0) for (const k in data) data[k].splice(0, cut);
}

function events(s) {
  const where = `${s.session} ${s.t_s.toFixed(3)} s`;
  const same = last !== null && last.session_index === s.session_index;
  for (const [m, key] of [["A", "gate_a"], ["B", "gate_b"]]) {
    if (same && last[key] !== s[key]) {
      logItem($("mosfet-log"), `${where}: MOSFET ${m} ${onOff(s[key])}`,
              { mosfet: m, on: String(s[key]), session: s.session });
    }
  }
  for (const name of s.fault_names) {
    const key = `${s.session_index}/${name}`;
    const had = same && last.fault_names.includes(name);
    if (!had) {
      logItem($("fault-log"), `${where}: ${name}`, { fault: name, session: s.session });
      faultsSeen[key] = true;
    }
  }
}

function state(s) {
  $("session").textContent = s.session + (s.running ? "" : " (ended)");
  $("time").textContent = s.t_s.toFixed(2);
  $("samples").textContent = String(samples);
  for (const [id, key] of [["mosfet-a", "gate_a"], ["mosfet-b", "gate_b"]]) {
    $(id).textContent = onOff(s[key]);
    $(id).dataset.on = String(s[key]);
  }
  $("em-state").textContent = s.em_state_name;
  $("digipot").textContent = String(s.digipot_code);
  $("fault-now").textContent = s.fault_names.length ? s.fault_names.join(", ") : "none";
  $("fault-now").dataset.fault = String(s.fault);
  for (const k of ["frames_tx", "frames_rx", "e2e_errors", "reply_timeouts", "overruns", "frame_errors",
                   "dropped"]) {
    $("c-" + k).textContent = String(s[k]);
  }
}

function redraw() {
  if (!dirty) return;
  dirty = false;
  for (const p of plots) {
    p.plot.setData([data.x].concat(p.spec.series.map((s) => data[s.key])));
    p.el.dataset.points = String(data.x.length);
  }
}

function connect() {
  const es = new EventSource("/stream");
  es.onopen = () => { $("status").textContent = "live"; $("status").dataset.state = "live"; };
  es.onerror = () => {
    const closed = es.readyState === EventSource.CLOSED;
    $("status").textContent = closed ? "closed" : "reconnecting";
    $("status").dataset.state = closed ? "closed" : "reconnecting";
  };
  es.onmessage = (ev) => {
    const s = JSON.parse(ev.data);
    samples++;
    events(s);
    push(s);
    state(s);
    last = s;
    dirty = true;
  };
}

setInterval(redraw, REDRAW_MS);
window.addEventListener("resize", () => {
  for (const p of plots) p.plot.setSize({ width: plotWidth(), height: 200 });
});
connect();
