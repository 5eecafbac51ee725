"""`eha demo --out out/demo` (what `make demo` runs): the main job end to end, over the wire.

Two closed-loop lockstep sessions, each with its own plant process (`python -m
hil.plant.server`, SLCAN adapter emulation on 127.0.0.1) and the firmware in this process
talking to it through `can.Bus(interface="slcan", channel="socket://127.0.0.1:PORT")`:

* controlled: the firmware's passivity-clipped LQG (POLICY_LQG);
* passive: the same firmware holding the passive digipot code (POLICY_PASSIVE): same wire,
  same road (C class, 20 m/s, same seed), same energy manager.

The plant runs the bypass discharge topology by default (docs/physics.md#item-10): in the paper's
literal circuit the generator has no load while MOSFET B discharges the bank, and a bank that
crosses 9 V early leaves both sessions an open-circuit damper for the rest of the run, which
makes the passive-vs-controlled comparison say nothing (`--discharge-topology literal` runs it
and the report says how long the generator was loaded).

The supercap starts at 8.9 V (default), so within the run it crosses 9 V and the energy
manager switches MOSFET A off and B on (dead time between). Printed: a Table-2 style report
(sigma_a, its ISO 2631-1 Wk-weighted value and its band split, sigma_Fd, sigma_Preg, the
harvested energy and what of it reached the bank and the battery, the real efficiency beside
eta as the paper defines it (eq 22), supercap energy gained, MOSFET switch times; passive vs
controlled and the change), and the bus load from the
DBC. Written to --out:

    controlled/frames.blf, controlled/session.json, controlled/plant_truth.csv
    passive/frames.blf,    passive/session.json,    passive/plant_truth.csv
    sprung_acceleration.png, tyre_load.png, regen_power.png, supercap_mosfets.png
    demo_report.json       (the figures of the printed report)
    report.html            (self-contained session report: identity, metrics, plots, faults, counters)

`--xcp HOST:PORT` serves XCP on TCP beside the controlled session (hil.xcp, docs/xcp.md): a
measurement and calibration master (pyxcp, CANape) records its firmware's signals on the 1 ms
and 10 ms events, losslessly (lockstep waits for the DAQ queue), and reads the calibration
pages; `--xcp-wait S` holds that session's start until the master started DAQ (at most S s).
`--xcp-can [--xcp-can-ids MASTER,SLAVE]` serves XCP on CAN on the controlled session's own bus
instead (docs/xcp.md#xcp-on-can): the plant process's endpoint is a small bus, and the demo
prints `XCP can socketcand://127.0.0.1:PORT ids 0x7F0,0x7F1` where the master joins it
(python-can's socketcand interface, channel can0) for calibration and the 10 ms event.

`--fault NAME@START[-END]` (repeatable) switches a plant-side fault on in both sessions (the
plant process's own syntax, checked here first); `--live HOST:PORT` shows both sessions live in
a browser or as a server-sent event stream (hil.live, docs/live.md), `--live-hold S` keeps that
view up S seconds after the passive session.

The performance figures come from the plant's physical outputs per step (the truth CSV the
plant process writes: tyre load and regen power are not on the wire), sampled at the end of
every control period like the batch simulator's metrics (plant_sim.metrics).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from eha_common.errors import InputError
from eha_common.fileio import write_json_atomic, write_text_atomic
from firmware_py.controller import POLICY_LQG, POLICY_PASSIVE
from hil.controller import runner
from hil.controller.runner import LockstepRun, run_lockstep
from hil.controller.session import add_firmware_argument
from hil.host.stopping import stop_on_signals
from hil.live.address import add_live_arguments
from hil.live.server import run_with_live
from hil.wire.busload import bus_load
from hil.wire.protocol import PLANT_FAULTS, parse_plant_fault
from hil.xcp.cli import add_xcp_arguments, announce_line, xcp_from_args
from plant_sim.comfort import BAND_NAMES
from plant_sim.eha import PlantCoefficients
from plant_sim.metrics import metrics_from_series
from plant_sim.params import dumps_params, load_params
from plant_sim.storage import SECONDS_PER_HOUR, StorageCoefficients, battery_ocv, load_path
from tools.cliargs import add_plant_fmu_arguments, check_plant_fmu_arguments, dbc_xcp_can_ids
from tools.outputs.mf4 import log_to_mf4
from tools.outputs.plots import new_figure, save_png
from tools.outputs.report import demo_report
from tools.tune.modes import (
    CHANGE_ROWS,
    TUNE_DATA,
    best_passive_code,
    damping_ratio,
    mean_figures,
    paired_changes,
    trade_line,
)

PASSIVE_STYLE = {"color": "tab:blue", "lw": 0.8, "label": "passive"}
CONTROLLED_STYLE = {"color": "tab:red", "lw": 0.8, "label": "controlled (LQG)"}


class DemoInputError(InputError):
    pass


def read_truth(path: Path) -> dict[str, np.ndarray]:
    truth = {k: np.array(v) for k, v in runner.read_truth(path).items()}
    rows = len(next(iter(truth.values()), ()))
    if rows < 2:
        raise DemoInputError(f"{path}: the plant wrote {rows} rows, at least 2 expected")
    return truth


def switch_times(truth: dict[str, np.ndarray]) -> list[dict]:
    """Every change of the gate levels the plant applied: time (s) and which MOSFET did what."""
    a, b, t = truth["gate_a"].astype(int), truth["gate_b"].astype(int), truth["time_s"]
    out = []
    for i in range(1, len(t)):
        if a[i] != a[i - 1]:
            out.append({"time_s": round(float(t[i]), 3), "mosfet": "A", "on": bool(a[i])})
        if b[i] != b[i - 1]:
            out.append({"time_s": round(float(t[i]), 3), "mosfet": "B", "on": bool(b[i])})
    return out


def figures(truth: dict[str, np.ndarray], co: PlantCoefficients, capacitance_f: float, dt_s: float,
            bypass: bool, battery_capacity_as: float = float("nan"), battery_ocv_v=None) -> dict:
    # row 0 is the state before the first period; the metrics take the end of every period
    s = slice(1, None)
    bank_v = truth.get("supercap_bank_v")
    bank_j = None if bank_v is None else 0.5 * capacitance_f * (float(bank_v[-1]) ** 2 - float(bank_v[0]) ** 2)
    battery_j = None
    if "battery_soc" in truth and battery_ocv_v is not None:
        # the charge that reached the battery times its open-circuit voltage (plant_sim.metrics)
        soc = truth["battery_soc"]
        battery_j = float(battery_capacity_as * (soc[-1] - soc[0]) * battery_ocv_v(float(np.mean(soc))))
    m = metrics_from_series(co, truth["sprung_acc_m_s2"][s], truth["tyre_dynamic_force_n"][s],
                            truth["regen_power_w"][s], truth["suspension_velocity_m_s"][s],
                            rod_force=truth["actuator_force_n"][s] if "actuator_force_n" in truth else None,
                            dt_s=dt_s, bank_energy_j=bank_j, battery_energy_j=battery_j).as_dict()
    v = truth["supercap_voltage_v"]
    return {
        "sigma_a_m_s2": m["sigma_a"], "sigma_fd_n": m["sigma_fd"], "sigma_preg_w": m["sigma_preg"],
        "eta_paper_eq22_pct": 100.0 * m["eta"], "xi": m["xi"],
        "supercap_v_start": float(v[0]), "supercap_v_end": float(v[-1]), "supercap_v_max": float(v.max()),
        "supercap_energy_gained_j": 0.5 * capacitance_f * (float(v[-1]) ** 2 - float(v[0]) ** 2),
        "regenerated_energy_j": float(truth["regen_power_w"][s].sum() * dt_s),
        "mosfet_switches": switch_times(truth),
        # MOSFET A on, or the bypass topology: the generator has a load path (docs/physics.md#item-10)
        "loaded_pct": 100.0 * float(load_path(truth["gate_a"][s], truth["gate_b"][s], 1.0 if bypass else 0.0).mean()),
        # ISO 2631-1 Wk-weighted comfort and the band split of sigma_a (plant_sim.comfort)
        "sigma_a_wk_m_s2": m["sigma_a_wk"],
        **{f"{k}_m_s2": m[k] for k in BAND_NAMES},
        # harvested energy = the paper's regenerated energy; what reached bank and battery beside it
        "harvested_energy_j": m["harvested_energy_j"], "bank_energy_j": m["bank_energy_j"],
        "battery_energy_j": m["battery_energy_j"],
        # the real efficiency (harvested over what the damper dissipated) beside the paper's eq (22)
        "eta_actual_damper_pct": 100.0 * m["eta_actual_damper"],
    }


def _change(before: float, after: float) -> str:
    if before == 0 or not math.isfinite(before) or not math.isfinite(after):
        return "-"
    return f"{100.0 * (after - before) / abs(before):+.2f} %"


REPORT_ROWS = (("sigma_a_m_s2", "sigma_a (m/s^2)", "{:.4f}"),
               ("sigma_a_wk_m_s2", "sigma_a ISO 2631-1 Wk (m/s^2)", "{:.4f}"),
               ("sigma_a_0_3hz_m_s2", "  sigma_a 0-3 Hz (m/s^2)", "{:.4f}"),
               ("sigma_a_3_7hz_m_s2", "  sigma_a 3-7 Hz (m/s^2)", "{:.4f}"),
               ("sigma_a_7_15hz_m_s2", "  sigma_a 7-15 Hz (m/s^2)", "{:.4f}"),
               ("sigma_a_15_50hz_m_s2", "  sigma_a 15-50 Hz (m/s^2)", "{:.4f}"),
               ("sigma_fd_n", "sigma_Fd (N)", "{:.1f}"),
               ("sigma_preg_w", "sigma_Preg (W)", "{:.2f}"),
               ("harvested_energy_j", "harvested energy, int P_reg (J)", "{:.2f}"),
               ("bank_energy_j", "  reached the supercap bank (J)", "{:.2f}"),
               ("battery_energy_j", "  reached the battery (J)", "{:.2f}"),
               ("eta_actual_damper_pct", "real efficiency: harvest/dissipated (%)", "{:.2f}"),
               ("eta_paper_eq22_pct", "eta, the paper's definition eq 22 (%)", "{:.2f}"),
               ("supercap_energy_gained_j", "supercap energy gained (J)", "{:.2f}"),
               ("regenerated_energy_j", "regenerated energy I^2 R0 (J)", "{:.2f}"),
               ("supercap_v_end", "supercap voltage at the end (V)", "{:.3f}"),
               ("loaded_pct", "time the generator had a load (%)", "{:.1f}"))


def report_rows(passive: dict, controlled: dict) -> list[list[str]]:
    """The Table-2 rows: label, passive, controlled, change (formatted)."""
    return [[label, fmt.format(passive[key]), fmt.format(controlled[key]), _change(passive[key], controlled[key])]
            for key, label, fmt in REPORT_ROWS]


def report(passive: dict, controlled: dict, duration_s: float, road: str, speed: float, topology: str) -> str:
    rows = [f"Table 2 style: ISO 8608 class {road} road, {speed:g} m/s, {duration_s:g} s, lockstep over the SLCAN "
            f"socket, "
            f"discharge topology {topology}",
            f"{'':<40} {'passive':>12} {'controlled':>12} {'change':>10}"]
    for label, p, c, change in report_rows(passive, controlled):
        rows.append(f"{label:<40} {p:>12} {c:>12} {change:>10}")
    for name, fig in (("passive", passive), ("controlled", controlled)):
        sw = fig["mosfet_switches"]
        text = ", ".join(f"{s['mosfet']} {'on' if s['on'] else 'off'} {s['time_s']:.3f}" for s in sw[:8])
        more = f" (+{len(sw) - 8} more)" if len(sw) > 8 else ""
        rows.append(f"MOSFET switches, {name} (s): {text or 'none'}{more}")
    return "\n".join(rows)


def _plot_pair(path: Path, t: np.ndarray, passive: np.ndarray, controlled: np.ndarray, *, title: str, ylabel: str,
               unit: str) -> Path:
    fig, ax = new_figure()
    a = ax[0][0]
    rms = lambda x: float(np.sqrt(np.mean(x * x)))  # noqa: E731
    a.plot(t, passive, **{**PASSIVE_STYLE, "label": f"passive (RMS {rms(passive):.3g} {unit})"})
    a.plot(t, controlled, **{**CONTROLLED_STYLE, "label": f"controlled (RMS {rms(controlled):.3g} {unit})"})
    a.set_title(title)
    a.set_xlabel("time (s)")
    a.set_ylabel(ylabel)
    a.grid(True, alpha=0.3)
    a.legend(loc="upper right", fontsize=8)
    return save_png(fig, path)


def plots(out: Path, passive: dict[str, np.ndarray], controlled: dict[str, np.ndarray]) -> list[Path]:
    n = min(len(passive["time_s"]), len(controlled["time_s"]))
    t = controlled["time_s"][1:n]
    p = {k: v[1:n] for k, v in passive.items()}
    c = {k: v[1:n] for k, v in controlled.items()}
    paths = [
        _plot_pair(out / "sprung_acceleration.png", t, p["sprung_acc_m_s2"], c["sprung_acc_m_s2"],
                   title="Sprung-mass acceleration", ylabel="x2'' (m/s^2)", unit="m/s^2"),
        _plot_pair(out / "tyre_load.png", t, p["tyre_dynamic_force_n"], c["tyre_dynamic_force_n"],
                   title="Tyre dynamic load kt (x1 - z)", ylabel="F_d (N)", unit="N"),
        _plot_pair(out / "regen_power.png", t, p["regen_power_w"], c["regen_power_w"],
                   title="Regenerated power I^2 R0", ylabel="P_reg (W)", unit="W"),
    ]
    fig, ax = new_figure(2, 1, height_in=2.8)
    top, bottom = ax[0][0], ax[1][0]
    top.plot(t, p["supercap_voltage_v"], **PASSIVE_STYLE)
    top.plot(t, c["supercap_voltage_v"], **CONTROLLED_STYLE)
    top.axhline(9.0, color="grey", lw=0.6, ls="--", label="9 V: discharge threshold")
    top.set_ylabel("supercap (V)")
    top.set_title("Supercap bank voltage and MOSFET states")
    top.grid(True, alpha=0.3)
    top.legend(loc="lower right", fontsize=8)
    bottom.step(t, c["gate_a"] + 2.2, where="post", color="tab:green", lw=0.9, label="controlled: A (charge)")
    bottom.step(t, c["gate_b"] + 2.2, where="post", color="tab:purple", lw=0.9, label="controlled: B (discharge)")
    bottom.step(t, p["gate_a"], where="post", color="tab:green", lw=0.9, ls="--", label="passive: A")
    bottom.step(t, p["gate_b"], where="post", color="tab:purple", lw=0.9, ls="--", label="passive: B")
    bottom.set_yticks([0, 1, 2.2, 3.2], ["off", "on", "off", "on"])
    bottom.set_xlabel("time (s)")
    bottom.set_ylabel("gate")
    bottom.grid(True, alpha=0.3)
    bottom.legend(loc="center right", fontsize=7)
    paths.append(save_png(fig, out / "supercap_mosfets.png"))
    return paths


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", help="output directory (default out/demo)")
    parser.add_argument("--duration", type=float, default=6.0,
                        help="simulated seconds per session, each setting on each seed (default 6: 15 sessions "
                             "stay well under two minutes on 2 cores; Table 2's one road was 10 s)")
    parser.add_argument("--supercap-initial-v", type=float, default=8.9,
                        help="initial supercap voltage, V (default 8.9: it crosses 9 V during the run)")
    parser.add_argument("--seed", type=int, default=1, help="road and sensor-noise seed")
    add_firmware_argument(parser)
    parser.add_argument("--params", default="paper_table1", help="parameter set of the plant process")
    parser.add_argument("--log-format", choices=("blf", "asc", "mf4"), default="blf",
                        help="frame log format: blf (default), asc, or mf4 (logged as BLF while the sessions "
                             "run, the crash-safe log, and written as frames.mf4 beside it at a clean stop)")
    parser.add_argument("--fault", action="append", default=[], metavar="NAME@START[-END]",
                        help=f"plant-side fault in both sessions over plant steps START..END-1 (1 ms each; no END: "
                             f"to the end), repeatable: {', '.join(PLANT_FAULTS)} (docs/wire.md#the-plant-process)")
    add_plant_fmu_arguments(parser)
    add_live_arguments(parser)
    add_xcp_arguments(parser, "controlled session")
    parser.add_argument("--discharge-topology", choices=("set", "literal", "bypass"), default="bypass",
                        help="storage discharge topology: the bypass fix of docs/physics.md#item-10 (default: the "
                             "generator keeps its load while B discharges, so passive and controlled are compared "
                             "loaded), the paper's literal circuit (no generator load while B discharges: from the "
                             "9 V crossing on both runs are an open-circuit damper), or the parameter set's own")


# The settings the demo compares, in column order: the set's passive code, the best passive
# setting for comfort (the tuning study's), and the three drive modes of the firmware.
SETTINGS = ("passive", "best_passive", "comfort", "balanced", "harvest")
SETTING_LABELS = {"passive": "passive", "best_passive": "best passive", "comfort": "comfort",
                  "balanced": "balanced", "harvest": "harvest"}

def _session_run(name: str, setting: str, args: argparse.Namespace, out: Path, ticks: int, seed: int,
                 params_arg: str, road: str, speed: float, faults: tuple[str, ...],
                 best_code: int) -> LockstepRun:
    from hil.wire.protocol import DRIVE_MODES

    passive = setting in ("passive", "best_passive")
    return LockstepRun(out_dir=str(out / name), ticks=ticks, seed=seed, transport="slcan", params=params_arg,
                       road=road, speed_m_s=speed, supercap_initial_v=args.supercap_initial_v,
                       policy=POLICY_PASSIVE if passive else POLICY_LQG,
                       firmware="py" if setting == "best_passive" else args.firmware,
                       passive_code=best_code if setting == "best_passive" else None,
                       log_name="frames.asc" if args.log_format == "asc" else "frames.blf",
                       plant_faults=faults, plant_fmu=args.plant_fmu, fmu_map=args.fmu_map,
                       drive_mode=None if passive else f"{setting}@0" if setting in DRIVE_MODES else None)


def _run_one(job: tuple) -> tuple:
    """One lockstep session (a worker's call): (name, outcome fields) or (name, error text)."""
    name, run = job
    try:
        o = run_lockstep(run)
    except Exception as exc:  # noqa: BLE001 - reported by the caller with the session's name
        return name, None, f"{type(exc).__name__}: {exc}"
    return name, (o.record, str(o.log_path), str(o.record_path), str(o.truth_path)), None


def plant_faults(specs: list[str], ticks: int) -> tuple[str, ...]:
    """The --fault arguments, checked here (exit 2 naming the flag) before they go to the plant
    process in its own syntax; a window must start within the run's plant steps."""
    out = []
    for text in specs:
        spec = parse_plant_fault(text)
        if spec.start >= ticks:
            raise DemoInputError(f"--fault {text!r}: START {spec.start} is not within the {ticks} plant steps "
                                 f"(1 ms each) of a session of --duration {ticks / 1000:g} s")
        out.append(spec.to_arg())
    return tuple(out)


def modes_report(means: dict[str, dict], changes: dict, seeds: list[int], duration_s: float, road: str,
                 speed: float, topology: str, passive_info: dict, best_info: dict, trade: str) -> str:
    cols = [s for s in SETTINGS if s in means]
    w = 13
    rows = [f"ISO 8608 class {road} road, {speed:g} m/s, {duration_s:g} s per road, seeds "
            f"{', '.join(map(str, seeds))} (each setting on the same roads), lockstep over the SLCAN socket, "
            f"discharge topology {topology}",
            f"passive = the set's code {passive_info['digipot_code']} ({passive_info['resistance_ohm']:.2f} ohm, "
            f"body damping ratio {passive_info['damping_ratio']:.3f}); best passive = code {best_info['digipot_code']} "
            f"({best_info['resistance_ohm']:.2f} ohm, damping ratio {best_info['damping_ratio']:.3f}), the tuning "
            f"study's best fixed resistor for Wk comfort",
            "",
            f"{'mean over the seeds':<41}" + "".join(f"{SETTING_LABELS[c]:>{w}}" for c in cols)]
    for key, label, fmt in REPORT_ROWS:
        rows.append(f"{label:<42}" + "".join(f"{fmt.format(means[c][key]):>{w}}" for c in cols))
    rows.append("")
    others = [c for c in cols if c != "passive"]
    rows.append(f"{'paired change against passive, mean [min..max]':<42}"
                + "".join(f"{SETTING_LABELS[c]:>{w + 10}}" for c in others))
    for key, label in CHANGE_ROWS:
        cells = []
        for c in others:
            st = changes.get(c, {}).get(key)
            cells.append(f"{st['mean']:+.1f} [{st['min']:+.1f}..{st['max']:+.1f}]" if st else "-")
        rows.append(f"{label + ' (%)':<42}" + "".join(f"{x:>{w + 10}}" for x in cells))
    rows.append("")
    rows.append(trade)
    return "\n".join(rows)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _add_arguments(parser)
    parser.add_argument("--seeds", type=int, default=3,
                        help="road seeds per setting, from --seed on (default 3: the paired change's mean and "
                             "spread)")
    parser.add_argument("--modes", default="comfort,balanced,harvest",
                        help="the drive modes to run, comma separated (default all three; the vehicle frame the "
                             "plant sends selects each); balanced is always run (it is `controlled`)")
    parser.add_argument("--jobs", type=int, default=2,
                        help="sessions at a time, each in its own process with its plant process (default 2)")


def run(args: argparse.Namespace) -> int:
    if not math.isfinite(args.duration) or not 0.05 <= args.duration <= 600:
        raise DemoInputError(f"--duration {args.duration}: expected 0.05..600 s")
    params = load_params(args.params)
    vmax = params.storage.supercap_max_v
    if not math.isfinite(args.supercap_initial_v) or not 0 <= args.supercap_initial_v <= vmax:
        raise DemoInputError(f"--supercap-initial-v {args.supercap_initial_v}: expected 0..{vmax} V")
    if not 1 <= args.seeds <= 20:
        raise DemoInputError(f"--seeds {args.seeds}: expected 1..20")
    if not 1 <= args.jobs <= 16:
        raise DemoInputError(f"--jobs {args.jobs}: expected 1..16")
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in ("comfort", "balanced", "harvest")]
    if bad:
        raise DemoInputError(f"--modes {args.modes!r}: {', '.join(bad)}: expected comfort, balanced, harvest")
    args.mode_list = [m for m in ("comfort", "balanced", "harvest") if m in modes or m == "balanced"]
    faults = plant_faults(args.fault, int(round(args.duration * 1000)))
    check_plant_fmu_arguments(args)
    xcp = xcp_from_args(args, check_can_ids=dbc_xcp_can_ids)
    try:
        if getattr(xcp, "transport", None) == "can":
            # printed once the controlled session's plant is up: the master joins its bus (socketcand, can0)
            xcp.announce = lambda url: print(announce_line(xcp, "the controlled session's bus: socketcand channel "
                                                               "can0; its firmware"), flush=True)
        elif xcp is not None:
            print(f"XCP {xcp.url} (the controlled session's firmware; A2L: eha a2l --out FILE)", flush=True)
        return run_with_live(args, "demo", lambda live: _run(args, params, faults, live, xcp))
    finally:
        if xcp is not None:
            xcp.close()


def _missing_as_null(obj):
    """NaN (a figure of a truth column the plant did not fill: an FMU plant's, docs/fmi.md) as
    JSON null, everything else as it is."""
    if isinstance(obj, float) and math.isnan(obj):
        return None
    if isinstance(obj, dict):
        return {k: _missing_as_null(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_missing_as_null(v) for v in obj]
    return obj


def _fmu_stopped(name: str, record: dict) -> str | None:
    """Where an FMU plant's call failed mid-run: the line that says so (None: it did not)."""
    err = (record.get("plant") or {}).get("plant_fmu_error")
    return f"{name}: the plant stopped at step {record['plant']['steps']}: {err}" if err else None


def _run(args: argparse.Namespace, params, faults: tuple[str, ...], live, xcp=None) -> int:
    from concurrent.futures import ProcessPoolExecutor

    from firmware_py import constants as fw_constants

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params_arg = args.params
    if args.discharge_topology != "set" and args.discharge_topology != params.storage.discharge_topology:
        params = params.with_values(storage={"discharge_topology": args.discharge_topology})
        path = out / f"params_{args.discharge_topology}.toml"
        write_text_atomic(path, dumps_params(params, {"derived from": args.params,
                                                      "changed": f"storage.discharge_topology = "
                                                                 f"{args.discharge_topology}"}))
        params_arg = str(path)
    topology = params.storage.discharge_topology
    ticks = int(round(args.duration * 1000))
    road, speed = "C", 20.0
    best_code = best_passive_code(speed)
    seeds = [args.seed + i for i in range(args.seeds)]
    settings = ["passive", "best_passive", *args.mode_list]
    t_start = time.perf_counter()
    # the first seed's passive and balanced sessions keep the demo's directories passive/ and controlled/
    names = {}
    for i, seed in enumerate(seeds):
        for setting in settings:
            base = {"balanced": "controlled"}.get(setting, setting)
            names[(setting, seed)] = base if i == 0 else f"seed{seed}/{base}"
    jobs = [(names[k], _session_run(names[k], k[0], args, out, ticks, k[1], params_arg, road, speed, faults,
                                    best_code)) for k in names]
    print(f"[demo] {len(jobs)} lockstep sessions ({', '.join(SETTING_LABELS[s] for s in settings)} x seeds "
          f"{', '.join(map(str, seeds))}), {args.duration:g} s of C road at {speed:g} m/s each over the SLCAN "
          f"socket, {1 if live is not None else args.jobs} at a time", flush=True)
    results: dict[str, tuple] = {}

    def done(name: str, res: tuple) -> None:
        results[name] = res
        m = res[0]["metrics"]
        print(f"[demo] {name}: done, {m['ticks']} ticks in {m['wall_time_s']:.1f} s "
              f"({m['lockstep_realtime_factor']:.2f} x real time), reply timeouts {m['reply_timeouts']}, "
              f"E2E errors {m['e2e_errors']}, frames logged {m['frames_logged']}, drive mode "
              f"{m['drive_mode']['active']} ({time.perf_counter() - t_start:.1f} s wall)", flush=True)

    # the first seed's controlled and passive sessions run here, with their progress and the live
    # view; the others after them, --jobs at a time, each in a worker process
    head: list = []
    rest: list = []
    for job in jobs:
        (head if job[0] in ("controlled", "passive") else rest).append(job)
    head.sort(key=lambda j: j[0] != "controlled")
    with stop_on_signals() as stop:
        for name, run_cfg in head + (rest if live is not None or args.jobs == 1 else []):
            if stop.requested:
                break
            t0 = time.perf_counter()

            def progress(k: int, name=name, t0=t0) -> None:
                print(f"[demo] {name}: {k / 1000:.1f} / {ticks / 1000:.1f} s simulated "
                      f"({time.perf_counter() - t0:.1f} s wall)", flush=True)

            o = run_lockstep(run_cfg, progress=progress, stop=stop,
                             live=live.session(name) if live is not None and name in ("controlled", "passive")
                             else None, xcp=xcp if name == "controlled" else None,
                             xcp_wait_s=args.xcp_wait if xcp is not None and name == "controlled" else 0.0)
            done(name, (o.record, str(o.log_path), str(o.record_path), str(o.truth_path)))
            if _fmu_stopped(name, o.record):
                print(f"eha demo: {_fmu_stopped(name, o.record)}; logs and records in {out}/ (no report)",
                      file=sys.stderr)
                return 2
        if not stop.requested and rest and live is None and args.jobs > 1:
            with ProcessPoolExecutor(max_workers=args.jobs) as pool:
                for name, res, err in pool.map(_run_one, rest):
                    if err is not None:
                        print(f"eha demo: session {name}: {err}", file=sys.stderr)
                        return 1
                    done(name, res)
                    if _fmu_stopped(name, res[0]):
                        print(f"eha demo: {_fmu_stopped(name, res[0])}; logs and records in {out}/ (no report)",
                              file=sys.stderr)
                        pool.shutdown(cancel_futures=True)
                        return 2
                    if stop.requested:
                        pool.shutdown(cancel_futures=True)
                        break
    if args.log_format == "mf4":
        for name, res in results.items():
            mf4, counts = log_to_mf4(Path(res[1]))
            print(f"[demo] {name}: {counts['frames']} frames -> {mf4}", flush=True)
    if stop.requested:
        stopped = [f"{n} at tick {r[0]['stop']['at_tick']}" for n, r in results.items()
                   if r[0].get("stop", {}).get("reason") not in (None, "completed")]
        print(f"eha demo: stopped by {stop.reason.upper()} ({', '.join(stopped) or 'between sessions'}; "
              f"{len(results)} of {len(jobs)} sessions run); logs and records in {out}/ (no report)", file=sys.stderr)
        return stop.exit_code()
    co = PlantCoefficients.from_params(params)
    cap = params.storage.supercap_capacitance_f
    cap_as = params.storage.battery_capacity_ah * SECONDS_PER_HOUR
    sc = StorageCoefficients.from_params(params.storage)
    truths = {name: read_truth(Path(res[3])) for name, res in results.items()}
    figs = {name: figures(truths[name], co, cap, 1e-3, topology == "bypass", cap_as,
                          lambda soc: float(battery_ocv(soc, sc))) for name in truths}
    for name, res in results.items():
        figs[name]["drive_mode"] = res[0]["metrics"]["drive_mode"]
    per_seed = {s: [figs[names[(s, seed)]] for seed in seeds] for s in settings}
    means = {s: mean_figures(per_seed[s]) for s in settings}
    gen = params.generator
    r_of = gen.digipot_resistance_ohm
    passive_code = int(fw_constants.DIGIPOT_PASSIVE_CODE)
    passive_info = {"digipot_code": passive_code, "resistance_ohm": r_of(passive_code),
                    "damping_ratio": damping_ratio(co, r_of(passive_code))}
    best_info = {"digipot_code": best_code, "resistance_ohm": r_of(best_code),
                 "damping_ratio": damping_ratio(co, r_of(best_code)), "source": str(TUNE_DATA.name)}
    changes = paired_changes(per_seed)
    k = np.asarray(fw_constants.GT_MODE_K).reshape(int(fw_constants.MODE_COUNT), -1)
    same = {m for i, m in enumerate(("comfort", "balanced", "harvest"))
            if m != "balanced" and m in args.mode_list and np.array_equal(k[i], k[1])}
    trade = trade_line(changes, same)
    text = modes_report(means, changes, seeds, args.duration, road, speed, topology, passive_info, best_info, trade)
    load = bus_load()
    first = seeds[0]
    for name in ("passive", "controlled"):
        sw = figs[name]["mosfet_switches"]
        listed = ", ".join(f"{s['mosfet']} {'on' if s['on'] else 'off'} {s['time_s']:.3f}" for s in sw[:8])
        more = f" (+{len(sw) - 8} more)" if len(sw) > 8 else ""
        text += f"\nMOSFET switches, {name}, seed {first} (s): {listed or 'none'}{more}"
    print()
    print(text)
    print()
    print(load.table())
    t_p, t_c = truths[names[("passive", first)]], truths[names[("balanced", first)]]
    pngs = plots(out, t_p, t_c)
    switched = any(s["mosfet"] == "B" and s["on"] for s in figs[names[("balanced", first)]]["mosfet_switches"])
    if not switched:
        print(f"[demo] note: the supercap did not reach 9 V within {args.duration:g} s: MOSFET B never switched on")
    gap = min(means["passive"]["loaded_pct"], means["balanced"]["loaded_pct"])
    if topology == "literal" and gap < 50.0:
        print(f"[demo] note: in the paper's literal circuit the generator has no load path while MOSFET B "
              f"discharges the bank (docs/physics.md#item-10): loaded only {means['passive']['loaded_pct']:.1f} % "
              f"(passive) / {means['balanced']['loaded_pct']:.1f} % (controlled) of this run, so both runs are "
              f"mostly an open-circuit damper; --discharge-topology bypass runs the documented fix")
    recs = {"passive": results[names[("passive", first)]][0], "controlled": results[names[("balanced", first)]][0]}
    html = demo_report(out, recs, {"passive": t_p, "controlled": t_c},
                       report_rows(figs["passive"], figs["controlled"]), pngs)
    wall = time.perf_counter() - t_start
    def over_seeds(setting: str) -> dict:
        return {"mean": means[setting], "per_seed": per_seed[setting],
                "change_vs_passive": changes.get(setting, {})}

    report_json = {
        "schema": "eha-demo", "version": 1, "duration_s": args.duration, "road_class": road, "speed_m_s": speed,
        "seed": args.seed, "seeds": seeds, "params": params_arg, "params_hash": params.hash,
        "discharge_topology": topology, "supercap_initial_v": args.supercap_initial_v,
        # `passive` and `controlled` (the balanced mode) are the first seed's sessions in passive/ and
        # controlled/, as before; each setting over all seeds is under its own name
        "passive": {**figs["passive"], **passive_info, **over_seeds("passive")}, "controlled": figs["controlled"],
        "best_passive": {**best_info, **over_seeds("best_passive")},
        **{m: over_seeds(m) for m in args.mode_list},
        "paired_change_vs_passive": changes, "modes_trade": trade,
        "modes_same_gains_as_balanced": sorted(same),
        "bus_load_pct": load.load_pct, "mosfet_b_switched_on": switched, "wall_time_s": wall,
        "sessions": {name: {"log": res[1], "record": res[2], "truth": res[3], "metrics": res[0]["metrics"]}
                     for name, res in results.items()},
        "plots": [str(p) for p in pngs], "report_html": str(html),
        "plant_fmu": args.plant_fmu, "fmu_map": args.fmu_map,
        **({"xcp": results["controlled"][0]["xcp"]} if xcp is not None else {}),
    }
    write_json_atomic(out / "demo_report.json", _missing_as_null(report_json))
    print(f"[demo] wrote {out}/: {len(results)} sessions (frames.blf, session.json, plant_truth.csv each; the first "
          f"seed's in passive/, controlled/ = balanced, best_passive/, comfort/, harvest/), "
          f"{', '.join(p.name for p in pngs)}, demo_report.json, report.html ({wall:.1f} s wall)")
    return 0


if __name__ == "__main__":
    from tools.cli import main
    sys.exit(main(["demo", *sys.argv[1:]]))
