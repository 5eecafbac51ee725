"""The `eha faults` matrix as a self-contained report.html (tools.outputs.report's page):
each fault's detection and recovery ticks, and its timeline from the fault's own log."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

from tools.faults.matrix import TARGET_SAFE_TICKS, passed
from tools.outputs.plots import new_figure
from tools.outputs.report import COUNTERS, Report, figure_img, log_signals, step_plot, table


def faults_report(out_json: Path, matrix: Mapping) -> Path:
    rep = Report("eha faults: the fault-injection matrix")
    fw = matrix["firmware"]
    ident = [["firmware " + k, v] for k, v in fw.items()] + \
            [[k, v] for k, v in matrix["configuration"].items()] + \
            [["stop", matrix["stop"]], ["versions", matrix["versions"]]]
    rep.add("identity", "Run identity", table(["", "value"], ident))
    s = matrix["summary"]
    rep.add("metrics", "Metrics", table(["summary", "value"], [[k, v] for k, v in s.items()]))
    rows, classes = [], []
    for r in matrix["faults"]:
        ok = passed(r)
        rows.append([r["fault"], r["side"], r["transport"], r["injected_at_tick"], r["cleared_at_tick"],
                     r["detected"], r["detected_by"], r["safe_tick"], r["ticks_to_safe"], r["recovered"],
                     r["recovery_ticks"], r["frames_lost_from_log"], "pass" if ok else "FAIL"])
        classes.append([""] * 5 + ["" if r["detected"] else "fail", "", "num", "num", "", "num", "num",
                                   "pass" if ok else "fail"])
    rep.add("matrix", f"Matrix (safe state target: {TARGET_SAFE_TICKS} ticks)",
            table(["fault", "side", "transport", "injected at tick", "cleared at tick", "detected", "detected by",
                   "safe at tick", "ticks to safe", "recovered", "recovery ticks", "frames lost", "result"],
                  rows, classes))
    body = []
    results = list(matrix["faults"])
    if results:
        fig, ax = new_figure(len(results), 1, height_in=1.15, width_in=8.0)
        for i, r in enumerate(results):
            a = ax[i][0]
            sig = log_signals(r["log"]) if Path(r["log"]).is_file() else {}
            tick = sig.get("EHA_STATUS.StatusTickIndex")
            if tick is not None and len(tick):
                step_plot(a, tick, (sig["EHA_STATUS.FaultCode"] != 0).astype(float), color="tab:red",
                          label="fault word")
            tcmd = sig.get("EHA_CMD.TickIndex")
            if tcmd is not None and len(tcmd):
                step_plot(a, tcmd, 0.5 * sig["EHA_CMD.GateA"], color="tab:green", lw=0.7, label="gate A")
            a.axvspan(r["injected_at_tick"], r["cleared_at_tick"], color="orange", alpha=0.3, label="fault window")
            if r["safe_tick"] is not None:
                a.axvline(r["safe_tick"], color="k", lw=0.8, ls="--", label="safe state")
            a.set_yticks([])
            a.set_ylabel(r["fault"], rotation=0, ha="right", fontsize=7)
            a.set_xlim(0, r["ticks"])
        ax[0][0].legend(loc="upper left", fontsize=6, ncol=4)
        ax[-1][0].set_xlabel("tick (from the frames' tick counters)")
        body.append(figure_img(fig, "fault timeline per case: window, fault word set, safe state, gate A"))
    rep.add("plots", "Plots", "".join(body) or "<p>No case ran.</p>")
    ev = [[r["fault"], r["injected_at_tick"], r["firmware_fault_bits"], r["wire_evidence"], r["safe_tick"],
           r["recovery_ticks"]] for r in results]
    rep.add("faults", "Fault timeline", table(["fault", "injected at tick", "firmware bits", "session evidence",
                                               "safe at tick", "recovery ticks"], ev))
    cnt = [[r["fault"], *(r["session_metrics"].get(k) for k in COUNTERS), r["injector"]] for r in results]
    rep.add("counters", "Link and E2E counters", table(["fault", *COUNTERS, "injector"], cnt))
    return rep.write(Path(out_json).parent / "report.html")
