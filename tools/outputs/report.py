"""Session reports: one self-contained `report.html` per run, to attach to a test ticket.

The page needs nothing but itself: no script, no style sheet or font from elsewhere, every
plot a PNG made with matplotlib (tools.outputs.plots) and embedded as a base64 `data:` URI, so it
opens from the file system, offline, in any browser. Built from the files the run already
wrote (session records, frame logs, the plant's truth CSV, the fault matrix), never from
numbers typed in.

* `demo_report(out, records, truths, figs, pngs)`: `eha demo` (controlled against passive,
  the PSD of the sprung acceleration of both);
* `session_report(out, record, jitter_us)`: one `eha rig` session (jitter histogram when the
  session ran in real time);
* and the pieces that tools.faults.report builds the `eha faults` matrix's page from.

Sections (their `id`s are stable, tests look for them): `identity`, `metrics`, `plots`,
`faults` (the fault timeline), `counters` (link and E2E), and `matrix` for `eha faults`.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from eha_common.fileio import write_text_atomic
from firmware_py.controller import FAULT_NAMES
from hil.wire.codec import FrameCodec
from hil.wire.log import recover_frames
from tools.outputs.plots import new_figure, pyplot

STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1100px; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; } td.num { text-align: right; font-family: monospace; }
td.fail { color: #b00; font-weight: bold; } td.pass { color: #070; }
figure { margin: 0.8em 0; } figcaption { font-size: 0.85em; color: #555; }
img { max-width: 100%; }
"""
COUNTERS = ("frames_tx", "frames_rx", "frames_logged", "e2e_errors", "sensor_a_counter_errors",
            "sensor_b_counter_errors", "reply_timeouts", "late_sensor_frames", "frame_errors", "link_errors")


def esc(value: Any) -> str:
    return html.escape(str(value))


def fmt(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return {True: "yes", False: "no", None: "-"}[value]
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict):
        return ", ".join(f"{k} {fmt(v)}" for k, v in value.items()) or "-"
    if isinstance(value, list):
        return ", ".join(fmt(v) for v in value) or "-"
    return str(value)


def table(headers: Sequence[str], rows: Iterable[Sequence[Any]], classes: Sequence[Sequence[str]] | None = None) -> str:
    head = "".join(f"<th>{esc(h)}</th>" for h in headers)
    body = []
    for i, row in enumerate(rows):
        cells = []
        for j, v in enumerate(row):
            cls = classes[i][j] if classes else ("num" if isinstance(v, (int, float)) and not isinstance(v, bool)
                                                 else "")
            cells.append(f'<td class="{cls}">{esc(fmt(v))}</td>' if cls else f"<td>{esc(fmt(v))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _img(png: bytes, alt: str) -> str:
    b64 = base64.b64encode(png).decode("ascii")
    return f'<figure><img alt="{esc(alt)}" src="data:image/png;base64,{b64}"><figcaption>{esc(alt)}</figcaption>' \
           f"</figure>"


def figure_img(fig, alt: str, dpi: int = 90) -> str:
    """A matplotlib figure as an embedded PNG (the figure is closed)."""
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    pyplot().close(fig)
    return _img(buf.getvalue(), alt)


def png_img(path: str | Path, alt: str) -> str:
    return _img(Path(path).read_bytes(), alt)


class Report:
    def __init__(self, title: str) -> None:
        self.title = title
        self.sections: list[tuple[str, str, str]] = []

    def add(self, sid: str, heading: str, body: str) -> None:
        self.sections.append((sid, heading, body))

    def render(self) -> str:
        nav = " | ".join(f'<a href="#{sid}">{esc(h)}</a>' for sid, h, _ in self.sections)
        parts = [f'<section id="{sid}"><h2>{esc(h)}</h2>{body}</section>' for sid, h, body in self.sections]
        return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{esc(self.title)}</title>'
                f"<style>{STYLE}</style></head><body><h1>{esc(self.title)}</h1><p>{nav}</p>"
                + "\n".join(parts) + "</body></html>\n")

    def write(self, path: str | Path) -> Path:
        return write_text_atomic(path, self.render())


# -- pieces shared by the reports ------------------------------------------------------------
def _transport(rec: Mapping) -> str:
    cfg = rec.get("configuration", {})
    t = cfg.get("transport_config") or cfg.get("transport")
    if isinstance(t, dict):
        return f"{t.get('kind')} {t.get('interface') or ''} {t.get('channel')} {t.get('bitrate') or ''}".strip()
    return str(t)


def _scheduling(rec: Mapping) -> str:
    if rec.get("mode") != "realtime":
        return "lockstep (one control period per command frame, no real-time clock)"
    s = rec.get("scheduling")
    if not s:
        return "real time, scheduling not applied"
    return f"real time, {s['policy']} priority {s['priority']} cpu {s['cpu']}" + \
        (f" (refused: {s['refused']})" if s.get("refused") else "")


def identity_section(records: Mapping[str, Mapping]) -> str:
    """Run identity per session: firmware build, parameter hashes, seed, transport, scheduling."""
    names = list(records)
    rows = []
    for label, get in (("status", lambda r: r.get("status")),
                       ("firmware build", lambda r: r["firmware"]["build"]),
                       ("firmware build id", lambda r: r["firmware"]["build_id"]),
                       ("firmware params hash", lambda r: r["firmware"]["params_hash"]),
                       ("firmware calibration hash", lambda r: r["firmware"]["calibration_hash"]),
                       ("firmware design hash", lambda r: r["firmware"]["design_hash"]),
                       ("plant / record params hash", lambda r: r.get("params_hash")),
                       ("seed", lambda r: r["configuration"].get("seed")),
                       ("policy", lambda r: r["configuration"].get("policy")),
                       ("ticks", lambda r: r["configuration"].get("ticks")),
                       ("transport", _transport),
                       ("scheduling", _scheduling),
                       ("DBC", lambda r: f"{r['configuration'].get('dbc')} "
                                         f"{(r.get('peer_identity') or {}).get('controller_dbc_hash', '')}"),
                       ("stop", lambda r: r.get("stop")),
                       ("frame log", lambda r: r.get("log")),
                       ("versions", lambda r: r.get("versions"))):
        rows.append([label, *(get(records[n]) for n in names)])
    return table(["", *names], rows)


def counters_section(records: Mapping[str, Mapping]) -> str:
    names = list(records)
    rows = [[k, *(records[n]["metrics"].get(k) for n in names)] for k in COUNTERS]
    rows.append(["plant HIL_DIAG", *(records[n]["metrics"].get("plant_diag") for n in names)])
    for key in ("e2e_errors", "link_errors", "missed_commands", "watchdog_trips", "shoot_through"):
        if any(key in (records[n].get("plant") or {}) for n in names):
            rows.append([f"plant {key}", *((records[n].get("plant") or {}).get(key) for n in names)])
    return table(["counter", *names], rows)


def fault_word_text(word: int) -> str:
    return "+".join(FAULT_NAMES[i] for i in range(len(FAULT_NAMES)) if word & (1 << i)) or "none"


def fault_timeline_section(records: Mapping[str, Mapping]) -> str:
    rows = []
    for name, rec in records.items():
        for e in rec.get("fault_events", []):
            what = fault_word_text(e["fault"]) if e["source"] == "firmware" else e.get("detail", "")
            rows.append([name, e["tick"], e["source"], f"0x{e['fault']:04X}", what, f"0x{e['previous']:04X}"])
    if not rows:
        return "<p>No fault event: the firmware's fault word stayed 0 and the link reported no failure.</p>"
    return table(["session", "tick", "source", "fault word", "bits / detail", "previous"], rows)


def log_signals(log_path: str | Path, codec: FrameCodec | None = None) -> dict[str, np.ndarray]:
    """The frame log decoded (raw values, the DBC's signal names): per message a structured
    set of arrays keyed "MESSAGE.Signal", plus "MESSAGE.t" (log timestamps, s from the first
    frame). A cut-off log gives what was there."""
    codec = codec or FrameCodec()
    frames, _ = recover_frames(log_path)
    t0 = frames[0].timestamp if frames else 0.0
    cols: dict[str, list[float]] = {}
    for f in frames:
        try:
            d = codec.decode(f, scaling=True)
        except Exception:  # noqa: BLE001 - a corrupt frame is counted in the record, not plotted
            continue
        cols.setdefault(f"{d.name}.t", []).append(f.timestamp - t0)
        for k, v in d.signals.items():
            cols.setdefault(f"{d.name}.{k}", []).append(float(v))
    return {k: np.asarray(v) for k, v in cols.items()}


def step_plot(ax, t, y, **kw):
    if len(t):
        ax.step(t, y, where="post", **kw)


def log_trace_plots(sig: Mapping[str, np.ndarray], title: str) -> list[str]:
    """Time traces, supercap / MOSFET timeline and fault word of one session from its log."""
    out = []
    fig, ax = new_figure(3, 1, height_in=2.0)
    a, b, c = ax[0][0], ax[1][0], ax[2][0]
    t = sig.get("EHA_SENSOR_A.t", np.array([]))
    for key, label in (("AdcSprungAcc", "sprung acc"), ("AdcUnsprungAcc", "unsprung acc"),
                       ("AdcDeflection", "deflection")):
        if f"EHA_SENSOR_A.{key}" in sig:
            a.plot(t, sig[f"EHA_SENSOR_A.{key}"], lw=0.7, label=label)
    a.set_ylabel("ADC (counts)")
    a.set_title(f"{title}: sensors (EHA_SENSOR_A)")
    a.legend(loc="upper right", fontsize=7)
    ts = sig.get("EHA_STATUS.t", np.array([]))
    if len(ts):
        b.plot(ts, sig["EHA_STATUS.DesiredForce"], lw=0.7, color="tab:red", label="force command (N)")
    b.set_ylabel("F (N)")
    tc = sig.get("EHA_CMD.t", np.array([]))
    if len(tc):
        b2 = b.twinx()
        step_plot(b2, tc, sig["EHA_CMD.DigipotCode"], lw=0.7, color="tab:grey", label="digipot code")
        b2.set_ylabel("digipot code")
    b.set_title("force command (EHA_STATUS) and digipot code (EHA_CMD)")
    if len(ts):
        step_plot(c, ts, sig["EHA_STATUS.FaultCode"], color="tab:red", lw=0.9)
    c.set_ylabel("fault word")
    c.set_xlabel("time (s, log timestamps)")
    c.set_title("firmware fault word (EHA_STATUS)")
    for x in (a, b, c):
        x.grid(True, alpha=0.3)
    out.append(figure_img(fig, f"{title}: sensor traces, force command and digipot code, fault word"))
    fig, ax = new_figure(2, 1, height_in=2.0)
    top, bottom = ax[0][0], ax[1][0]
    tb = sig.get("EHA_SENSOR_B.t", np.array([]))
    if len(tb):
        top.plot(tb, sig["EHA_SENSOR_B.AdcSupercapV"], lw=0.8, color="tab:orange")
    top.set_ylabel("supercap ADC (counts)")
    top.set_title(f"{title}: supercap (EHA_SENSOR_B) and MOSFET gates (EHA_CMD)")
    if len(tc):
        step_plot(bottom, tc, sig["EHA_CMD.GateA"] + 1.2, color="tab:green", label="A (charge)")
        step_plot(bottom, tc, sig["EHA_CMD.GateB"], color="tab:purple", label="B (discharge)")
    bottom.set_yticks([0, 1, 1.2, 2.2], ["B off", "B on", "A off", "A on"])
    bottom.set_xlabel("time (s, log timestamps)")
    for x in (top, bottom):
        x.grid(True, alpha=0.3)
    out.append(figure_img(fig, f"{title}: supercap voltage and MOSFET timeline"))
    return out


def jitter_histogram(deviation_us: Sequence[float], timing: Mapping) -> str:
    fig, ax = new_figure(height_in=2.8)
    a = ax[0][0]
    d = np.asarray(deviation_us, dtype=float)
    if d.size:
        a.hist(d, bins=min(100, max(10, d.size // 20)), color="tab:blue", log=True)
    j = timing["period_jitter_us"]
    a.set_title(f"period - {timing['period_us']:g} us over {d.size} ticks: |jitter| p50 {j['p50']:.0f} us, "
                f"p99 {j['p99']:.0f} us, max {j['max']:.0f} us; overruns {timing['overrun_pct']:.2f} %")
    a.set_xlabel("period deviation (us)")
    a.set_ylabel("ticks")
    a.grid(True, alpha=0.3)
    return figure_img(fig, "period jitter histogram of the real-time loop")


# -- the three reports -----------------------------------------------------------------------
def demo_report(out: Path, records: Mapping[str, Mapping], truths: Mapping[str, Mapping[str, np.ndarray]],
                metric_rows: Sequence[Sequence[Any]], pngs: Sequence[Path]) -> Path:
    from scipy.signal import welch

    rep = Report("eha demo: controlled (LQG) against passive, over the wire")
    rep.add("identity", "Run identity", identity_section(records))
    rep.add("metrics", "Metrics", table(["", "passive", "controlled", "change"], metric_rows))
    body = []
    fig, ax = new_figure(height_in=3.4)
    a = ax[0][0]
    for name, color in (("passive", "tab:blue"), ("controlled", "tab:red")):
        x = truths[name]["sprung_acc_m_s2"][1:]
        f, p = welch(x, fs=1000.0, nperseg=min(len(x), 1024))
        a.loglog(f[1:], p[1:], color=color, lw=0.9, label=f"{name} (RMS {np.sqrt(np.mean(x * x)):.3g} m/s^2)")
    a.axvspan(4.0, 8.0, color="grey", alpha=0.15, label="4-8 Hz (ISO 2631 most sensitive band)")
    a.set_xlabel("frequency (Hz)")
    a.set_ylabel("PSD ((m/s^2)^2/Hz)")
    a.set_title("PSD of the sprung-mass acceleration (Welch, plant truth)")
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=8)
    body.append(figure_img(fig, "PSD of the sprung acceleration, controlled against passive"))
    for p in pngs:
        body.append(png_img(p, Path(p).stem.replace("_", " ")))
    for name, rec in records.items():
        body += log_trace_plots(log_signals(rec["log"]), name)
    rep.add("plots", "Plots", "".join(body))
    rep.add("faults", "Fault timeline", fault_timeline_section(records))
    rep.add("counters", "Link and E2E counters", counters_section(records))
    return rep.write(out / "report.html")


def session_report(out: Path, record: Mapping, deviation_us: Sequence[float] | None = None,
                   title: str = "eha rig session") -> Path:
    rep = Report(title)
    rep.add("identity", "Run identity", identity_section({"session": record}))
    m = record["metrics"]
    rows = [[k, v] for k, v in m.items() if k != "plant_diag"]
    t = record.get("timing")
    if t:
        rows += [[f"timing.{k}", v] for k, v in t.items()]
    rep.add("metrics", "Metrics", table(["metric", "value"], rows))
    body = log_trace_plots(log_signals(record["log"]), "session")
    if t and deviation_us is not None:
        body.append(jitter_histogram(deviation_us, t))
    rep.add("plots", "Plots", "".join(body))
    rep.add("faults", "Fault timeline", fault_timeline_section({"session": record}))
    rep.add("counters", "Link and E2E counters", counters_section({"session": record}))
    return rep.write(out / "report.html")
