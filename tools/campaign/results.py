"""A campaign's output directory: its identity, the results as they come, and the tables.

    OUT/campaign.json    which campaign file this directory belongs to (its SHA-256), written first
    OUT/results.jsonl    one line per finished scenario, appended and flushed (fsync) as each ends
    OUT/results.csv      the same rows as a table, in scenario order, written at the end
    OUT/junit.xml        one test case per scenario
    OUT/summary.json     counts per invariant, the exit status

A run that was stopped or killed is started again with the same `--out`: the rows already in
results.jsonl are kept and only the missing scenarios run. A torn last line (the process died
while writing it) is cut off before anything is appended; a directory of another campaign
file is refused (exit 2)."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from eha_common.errors import InputError
from eha_common.fileio import write_json_atomic, write_text_atomic
from tools.campaign.invariants import LIMITS, NAMES
from tools.campaign.spec import Campaign

RUN_SCHEMA = "eha-campaign-run"
AXIS_COLUMNS = ("mode", "road", "speed_m_s", "duration_s", "seed", "supercap_initial_v", "params", "policy",
                "firmware", "fault", "fault_start_tick", "fault_window_ticks", "firmware_constants")
METRIC_COLUMNS = ("sigma_a", "sigma_fd", "sigma_preg", "eta", "passive_sigma_a", "passive_sigma_fd",
                  "sigma_a_vs_passive_pct", "sigma_fd_vs_passive_pct", "supercap_v_max", "supercap_v_end",
                  "ticks_run", "fault_ticks", "ticks_to_safe", "recovery_ticks", "fault_word", "detected_by",
                  "both_on_ticks", "min_dead_gap_ticks", "charge_at_cut_ticks", "frames_lost")
TIMING_COLUMNS = ("wall_s", "worker")
# metrics and checks added since: after every earlier column, so a column keeps its position
ADDED_METRIC_COLUMNS = ("supercap_bank_v_max", "supercap_bank_v_end", "injected_fault_bits",
                        "unexplained_fault_ticks", "unexplained_fault_word", "fs_use_sprung_acc_pct",
                        "fs_use_unsprung_acc_pct", "fs_use_deflection_pct", "fs_use_gen_current_pct")
ADDED_CHECKS = ("unexplained_faults",)
# the ISO 2631-1 comfort figures and the harvested energy (plant_sim.metrics), after the above
COMFORT_COLUMNS = ("sigma_a_wk", "sigma_a_0_3hz", "sigma_a_3_7hz", "sigma_a_7_15hz", "sigma_a_15_50hz",
                   "harvested_energy_j")
# the drive mode of the scenario and its changes against passive, after the above
MODE_COLUMNS = ("drive_mode", "sigma_a_wk_vs_passive_pct", "harvested_energy_vs_passive_pct")
# the table of the modes against passive: the changes it reports, by road class and speed
MODE_TABLE_METRICS = (("sigma_a_wk_vs_passive_pct", "Wk sigma_a"), ("sigma_fd_vs_passive_pct", "sigma_Fd"),
                      ("harvested_energy_vs_passive_pct", "harvest"))
_FIRST_CHECKS = tuple(n for n in NAMES if n not in ADDED_CHECKS)


class CampaignResumeError(InputError):
    """An output directory that belongs to another campaign file, or whose results cannot be read."""


class ResultStore:
    """OUT's campaign.json and results.jsonl."""

    def __init__(self, out: Path, campaign: Campaign) -> None:
        self.out = out
        self.campaign = campaign
        self.path = out / "results.jsonl"
        ident = out / "campaign.json"
        if ident.is_file():
            try:
                have = json.loads(ident.read_text(encoding="utf-8"))
            except ValueError as exc:
                raise CampaignResumeError(f"--out {out}: campaign.json is not readable ({exc})") from None
            if have.get("sha256") != campaign.sha256:
                raise CampaignResumeError(
                    f"--out {out}: holds the results of another campaign file ({have.get('campaign')}, sha256 "
                    f"{str(have.get('sha256'))[:12]}...), not of {campaign.path} (sha256 {campaign.sha256[:12]}...); "
                    f"use another --out or the same file")
        elif self.path.exists():
            raise CampaignResumeError(f"--out {out}: has results.jsonl but no campaign.json: not a campaign "
                                      f"directory this command wrote")
        else:
            out.mkdir(parents=True, exist_ok=True)
            write_json_atomic(ident, {"schema": RUN_SCHEMA, "version": 1, "campaign": str(campaign.path),
                                      "name": campaign.name, "sha256": campaign.sha256,
                                      "scenarios": len(campaign.scenarios)})
        self.rows: dict[str, dict] = {}
        self._load()

    def _load(self) -> None:
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        ids = {sc.id for sc in self.campaign.scenarios}
        good = 0
        pos = 0
        while pos < len(data):
            nl = data.find(b"\n", pos)
            if nl < 0:
                break   # a torn last line: the process died while writing it
            line = data[pos:nl]
            try:
                row = json.loads(line)
            except ValueError:
                if data.find(b"\n", nl + 1) < 0:
                    break   # the last line, cut short: ignored too
                lineno = data.count(b"\n", 0, pos) + 1
                raise CampaignResumeError(f"{self.path}: line {lineno} is not JSON; "
                                          f"the file is damaged beyond its last line") from None
            if row.get("id") not in ids:
                raise CampaignResumeError(f"{self.path}: row {row.get('id')!r} is not a scenario of "
                                          f"{self.campaign.path}")
            self.rows[row["id"]] = row
            pos = nl + 1
            good = pos
        if good < len(data):
            with self.path.open("r+b") as fh:   # cut the torn tail before anything is appended
                fh.truncate(good)

    def append(self, row: dict) -> None:
        line = json.dumps(row, separators=(",", ":")) + "\n"
        with self.path.open("a", encoding="utf-8") as fh:
            fh.write(line)
            fh.flush()
            os.fsync(fh.fileno())
        self.rows[row["id"]] = row

    def ordered(self) -> list[dict]:
        return sorted(self.rows.values(), key=lambda r: r["index"])


def failed_invariants(row: dict) -> list[str]:
    return [n for n, v in row["invariants"].items() if v["verdict"] == "fail"]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["id", "index", "name", *AXIS_COLUMNS, "firmware_label", *METRIC_COLUMNS, *_FIRST_CHECKS, "passed",
                "error", "logs", *TIMING_COLUMNS, *ADDED_METRIC_COLUMNS, *ADDED_CHECKS,
                *COMFORT_COLUMNS, *MODE_COLUMNS])
    for r in rows:
        m, inv, ax = r["metrics"], r["invariants"], r["axes"]
        w.writerow([r["id"], r["index"], r["name"], *(_cell(ax.get(k)) for k in AXIS_COLUMNS), r["firmware_label"],
                    *(_cell(m.get(k)) for k in METRIC_COLUMNS), *(inv[n]["verdict"] for n in _FIRST_CHECKS),
                    "no" if failed_invariants(r) else "yes", r.get("error") or "", r.get("logs") or "",
                    *(_cell(r["timing"].get(k)) for k in TIMING_COLUMNS),
                    *(_cell(m.get(k)) for k in ADDED_METRIC_COLUMNS), *(inv[n]["verdict"] for n in ADDED_CHECKS),
                    *(_cell(m.get(k)) for k in COMFORT_COLUMNS), _cell(ax.get("drive_mode", "balanced")),
                    *(_cell(m.get(k)) for k in MODE_COLUMNS[1:])])
    return buf.getvalue()


def summary(campaign: Campaign, rows: list[dict]) -> dict:
    per = {}
    for n in NAMES:
        verdicts = [r["invariants"][n]["verdict"] for r in rows]
        per[n] = {"limit": LIMITS[n] if not n.endswith("_vs_passive") else
                  rows[0]["invariants"][n]["limit"] if rows else LIMITS[n],
                  "pass": verdicts.count("pass"), "fail": verdicts.count("fail"), "n/a": verdicts.count("n/a")}
    failed = [r["id"] for r in rows if failed_invariants(r)]
    return {"schema": "eha-campaign-summary", "version": 1, "campaign": str(campaign.path), "name": campaign.name,
            "sha256": campaign.sha256, "scenarios": len(campaign.scenarios), "ran": len(rows),
            "passed": len(rows) - len(failed), "failed": failed, "invariants": per,
            "modes_vs_passive": modes_vs_passive(rows),
            "wall_s": round(sum(r["timing"]["wall_s"] or 0.0 for r in rows), 3)}


def modes_vs_passive(rows: list[dict]) -> list[dict]:
    """The drive modes against the passive run of the same road, by road class and speed: per
    cell and mode the mean, min and max over its scenarios (policy lqg, no fault injected, a
    passive reference computed: a campaign with bounds) of each change in MODE_TABLE_METRICS."""
    cells: dict[tuple, dict[str, list[dict]]] = {}
    for r in rows:
        ax, m = r["axes"], r["metrics"]
        if ax.get("policy") != "lqg" or ax.get("fault") != "none" or m.get("sigma_fd_vs_passive_pct") is None:
            continue
        cells.setdefault((ax["road"], float(ax["speed_m_s"])), {}).setdefault(
            ax.get("drive_mode", "balanced"), []).append(m)
    out = []
    for (road, speed), modes in sorted(cells.items()):
        for mode, ms in sorted(modes.items(), key=lambda kv: ("comfort", "balanced", "harvest").index(kv[0])):
            entry = {"road": road, "speed_m_s": speed, "drive_mode": mode, "scenarios": len(ms)}
            for key, _ in MODE_TABLE_METRICS:
                vals = [x[key] for x in ms if x.get(key) is not None]
                entry[key] = ({"mean": sum(vals) / len(vals), "min": min(vals), "max": max(vals)} if vals else None)
            out.append(entry)
    return out


def modes_table_text(table: list[dict]) -> str:
    """The modes against passive as text: one line per road class, speed and mode."""
    if not table:
        return ""
    head = f"{'modes against passive (%)':<28} {'mode':<9} {'n':>3}" + "".join(
        f" {label + ' mean [min..max]':>26}" for _, label in MODE_TABLE_METRICS)
    lines = [head]
    for e in table:
        cells = []
        for key, _ in MODE_TABLE_METRICS:
            v = e[key]
            cells.append(f" {v['mean']:+8.1f} [{v['min']:+.1f}..{v['max']:+.1f}]" if v else f" {'-':>26}")
        lines.append(f"{'road ' + e['road'] + ', ' + format(e['speed_m_s'], 'g') + ' m/s':<28} {e['drive_mode']:<9} "
                     f"{e['scenarios']:>3}" + "".join(f"{c:>27}" for c in cells))
    return "\n".join(lines)


def junit_text(campaign: Campaign, rows: list[dict]) -> str:
    from tools.outputs.junit import JunitCase, junit_document

    cases = []
    for r in rows:
        ax = r["axes"]
        bad = failed_invariants(r)
        failure = None
        if bad:
            text = "; ".join(f"{n}: {r['invariants'][n]['value']!r} (limit {r['invariants'][n]['limit']})" for n in bad)
            if r.get("error"):
                text += f"; error: {r['error']}"
            failure = (f"invariant(s) failed: {', '.join(bad)}", "InvariantFailed", text)
        out = f"logs={r.get('logs') or '-'} " + " ".join(f"{n}={v['verdict']}" for n, v in r["invariants"].items())
        cases.append(JunitCase(f"eha.campaign.{ax['mode']}.{ax['firmware']}", f"{r['id']} {r['name']}",
                               r["timing"]["wall_s"] or 0.0, failure, None, out))
    props = [("campaign", campaign.path), ("name", campaign.name), ("sha256", campaign.sha256),
             *((f"bounds.{k}", v) for k, v in campaign.bounds.items())]
    return junit_document("eha campaign", f"eha-campaign-{campaign.name}", props, cases)


def write_tables(out: Path, campaign: Campaign, rows: list[dict]) -> dict:
    write_text_atomic(out / "results.csv", csv_text(rows))
    write_text_atomic(out / "junit.xml", junit_text(campaign, rows))
    s = summary(campaign, rows)
    write_json_atomic(out / "summary.json", s)
    return s
