"""The campaign file: reading, checking and expanding it into scenarios.

A campaign file (TOML, schema "eha-campaign", version 1) names the axes of one or more
matrices; each `[[matrix]]` is the Cartesian product of its axes and the campaign is their
concatenation, in file order. Every scenario is plain data (`Scenario`), so it can travel to a
Dask worker. docs/workflows.md#scenario-campaigns lists every key.

Nothing is run here: a bad file is refused before the first scenario starts, with the file
and the key (`matrix[2].road`, `faults.frozen_sensor.start_s`, ...) named, exit 2.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from eha_common.errors import InputError
from firmware_py import constants as shipped
from hil.controller.session import FIRMWARE_POLICIES
from tools.faults.matrix import TARGET_SAFE_TICKS

SCHEMA = "eha-campaign"
VERSION = 1
MODES = ("wire", "inprocess")
BUILDS = ("py", "c", "arm")
# the road classes the plant process is valid for (`python -m hil.plant_server --help`: A..E)
ROAD_CLASSES = ("A", "B", "C", "D", "E")
# the speeds the firmware's gain table is designed for (firmware_py/firmware.toml's grid)
SPEED_MIN_M_S = float(shipped.GT_SPEED0_M_S)
SPEED_MAX_M_S = float(shipped.GT_SPEED0_M_S + (shipped.GT_BINS - 1) * shipped.GT_SPEED_STEP_M_S)
TRANSPORTS = ("slcan", "socketcand", "serial")

# Faults by where they act. Plant-side ones go through the plant's sensor filter (the plant
# process's --fault in wire mode, the same hil.plant.faults filter in process); HAL-level ones
# rewrite the statuses the firmware's HAL returns (both modes); wire ones need the wire.
PLANT_FAULTS = {"frozen_sensor": "frozen_sensor", "adc_out_of_range": "adc_range", "invalid_speed": "invalid_speed",
                "supercap_overvoltage": "overvoltage"}
HAL_FAULTS = ("adc_stale", "adc_error", "speed_stale")
WIRE_FAULTS = ("frame_drop", "frame_delay", "frame_duplicate", "bad_crc", "stale_alive_counter",
               "transport_disconnect", "plant_process_killed", "serial_garbage_bytes")
FAULTS = ("none", *PLANT_FAULTS, *HAL_FAULTS, *WIRE_FAULTS)
# a killed plant or an unplugged link does not come back within a session
NO_RECOVERY = ("plant_process_killed", "transport_disconnect")
# a bit clears FAULT_RECOVER_TICKS after its condition went; twice that is the recovery limit
RECOVERY_LIMIT_TICKS = 2 * int(shipped.FAULT_RECOVER_TICKS)
SAFE_LIMIT_TICKS = TARGET_SAFE_TICKS
FAULT_GRID_TICKS = 10   # EHA_SENSOR_B's cycle: fault starts and windows on its 10-tick grid

AXES = ("mode", "road", "speed_m_s", "duration_s", "seed_range", "supercap_initial_v", "params", "policy",
        "firmware", "faults", "drive_mode")
# the firmware's drive modes (the vehicle frame's DriveMode); a scenario runs one from its first tick
DRIVE_MODES = ("comfort", "balanced", "harvest")
# a bound may follow the shipped mode's measured change: "study" or "study + X" / "study - X"
# (percentage points) is the tuning study's paired mean change of the scenario's mode against
# the passive code at the study speed nearest the scenario's (tools/data/tune.json, `make tune`)
STUDY_DATA = Path(__file__).resolve().parents[1] / "data" / "tune.json"
STUDY_METRIC = {"sigma_a_vs_passive_max_pct": "sigma_a", "sigma_fd_vs_passive_max_pct": "sigma_fd"}
MATRIX_KEYS = (*AXES, "firmware_constants", "plant_fmu", "fmu_map")
RUN_KEYS = ("reply_timeout_s", "timeout_s", "transport", "logs")
BOUND_KEYS = ("sigma_a_vs_passive_max_pct", "sigma_fd_vs_passive_max_pct")
FAULT_KEYS = ("start_s", "window_s")
TOP_KEYS = ("schema", "version", "name", "description", "run", "bounds", "faults", "matrix")
DEFAULT_FAULT_START_S = 0.5
DEFAULT_FAULT_WINDOW_S = 0.02


class CampaignFileError(InputError):
    """A campaign file that cannot be run as written (the key and what was expected are named)."""


@dataclass(frozen=True)
class FaultWindow:
    start_tick: int
    window_ticks: int


@dataclass(frozen=True)
class RunSettings:
    reply_timeout_s: float = 0.5
    timeout_s: float = 300.0
    transport: str = "slcan"
    logs: str = "failed"    # in-process scenarios: "failed" (a trace only when an invariant fails) or "all"


@dataclass(frozen=True)
class Scenario:
    """One run of the matrix: its axes, plain data."""
    index: int
    mode: str
    road: str
    speed_m_s: float
    duration_s: float
    seed: int
    supercap_initial_v: float
    params: str            # a set name or a TOML path (resolved against the campaign file)
    policy: str
    firmware: str          # "py", "c" or "arm"
    fault: str
    fault_start_tick: int | None
    fault_window_ticks: int | None
    firmware_constants: str  # "designed", "shipped", or a constants module's path
    plant_fmu: str = ""      # an FMU as the plant (wire mode; the plant process's --plant-fmu, docs/fmi.md)
    fmu_map: str = ""        # its mapping file ("" : its variables by their names)
    drive_mode: str = "balanced"   # DRIVE_MODES: the mode the vehicle frame selects

    @property
    def id(self) -> str:
        return f"s{self.index:05d}"

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s * 1000))

    @property
    def name(self) -> str:
        fw = "" if self.firmware_constants == "designed" else f"/{Path(self.firmware_constants).stem}"
        plant = f"/fmu:{Path(self.plant_fmu).stem}" if self.plant_fmu else ""
        return (f"{self.mode}/{self.firmware}{fw}/{self.policy}/{Path(self.params).stem}{plant}/{self.road}"
                f"/{self.speed_m_s:g}mps/{self.duration_s:g}s/seed{self.seed}/{self.supercap_initial_v:g}V/{self.fault}"
                + ("" if self.drive_mode == "balanced" else f"/{self.drive_mode}"))

    def axes(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("index")
        return d


@dataclass(frozen=True)
class Campaign:
    path: Path
    sha256: str
    name: str
    description: str
    run: RunSettings
    bounds: dict[str, Any]     # BOUND_KEYS -> a number or a "study[ + X]" rule; per mode: [bounds.<mode>]
    scenarios: tuple[Scenario, ...]

    def bounds_for(self, sc: Scenario) -> dict[str, float]:
        """The bounds of one scenario in percent: its mode's table over the campaign's, each rule
        resolved against the study's measured change of that mode."""
        merged = {k: v for k, v in self.bounds.items() if k in BOUND_KEYS}
        merged.update(self.bounds.get(sc.drive_mode, {}))
        return {k: resolve_bound(v, k, sc.drive_mode, sc.speed_m_s) for k, v in merged.items()}


def _fail(src: str, key: str, msg: str) -> CampaignFileError:
    return CampaignFileError(f"{src}: {key}: {msg}")


def _known(src: str, where: str, table: dict, known: tuple[str, ...]) -> None:
    extra = sorted(set(table) - set(known))
    if extra:
        raise _fail(src, f"{where}{'.' if where else ''}{extra[0]}",
                    f"unknown key; expected one of {', '.join(known)}")


def _number(src: str, key: str, v: Any, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _fail(src, key, f"{v!r}: expected a finite number")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise _fail(src, key, f"{v!r}: expected {'>' if lo_open else '>='} {lo:g}")
    if hi is not None and v > hi:
        raise _fail(src, key, f"{v!r}: expected <= {hi:g}")
    return float(v)


def _list(v: Any) -> list:
    return list(v) if isinstance(v, list) else [v]


def _ticks_on_grid(src: str, key: str, seconds: float) -> int:
    ticks = seconds * 1000.0
    if abs(ticks - round(ticks)) > 1e-6 or round(ticks) % FAULT_GRID_TICKS:
        raise _fail(src, key, f"{seconds!r} s: expected a multiple of {FAULT_GRID_TICKS / 1000:g} s "
                              f"(EHA_SENSOR_B's {FAULT_GRID_TICKS}-tick cycle)")
    return int(round(ticks))


def _params_ref(src: str, key: str, v: Any, base: Path) -> str:
    if not isinstance(v, str) or not v:
        raise _fail(src, key, f"{v!r}: expected a parameter set name or a TOML path")
    if v.endswith(".toml"):
        p = Path(v)
        p = p if p.is_absolute() else (base / p)
        if not p.is_file():
            raise _fail(src, key, f"{v!r}: no such parameter file ({p})")
        return str(p.resolve())
    from plant_sim.params import load_params

    try:
        load_params(v)
    except InputError as exc:
        raise _fail(src, key, f"{v!r}: {exc}") from None
    return v


def _seed_range(src: str, key: str, v: Any) -> list[int]:
    if isinstance(v, int) and not isinstance(v, bool):
        v = [v, v]
    if (not isinstance(v, list) or len(v) != 2 or any(isinstance(e, bool) or not isinstance(e, int) for e in v)
            or v[0] < 0 or v[1] < v[0]):
        raise _fail(src, key, f"{v!r}: expected [FIRST, LAST], integers 0 <= FIRST <= LAST (both included)")
    return list(range(v[0], v[1] + 1))


def _faults_table(src: str, table: Any) -> dict[str, dict]:
    if not isinstance(table, dict):
        raise _fail(src, "faults", "expected a table of fault windows, [faults.NAME] start_s, window_s")
    for name, win in table.items():
        if name not in FAULTS or name == "none":
            raise _fail(src, f"faults.{name}", f"unknown fault; expected one of {', '.join(FAULTS[1:])}")
        if not isinstance(win, dict):
            raise _fail(src, f"faults.{name}", "expected a table with start_s and window_s")
        _known(src, f"faults.{name}", win, FAULT_KEYS)
    return table


def _window(src: str, name: str, faults: dict[str, dict], duration_s: float, mkey: str) -> FaultWindow:
    win = faults.get(name, {})
    start_s = _number(src, f"faults.{name}.start_s", win.get("start_s", DEFAULT_FAULT_START_S), lo=0.0, lo_open=True)
    window_s = _number(src, f"faults.{name}.window_s", win.get("window_s", DEFAULT_FAULT_WINDOW_S), lo=0.0,
                       lo_open=True)
    s = _ticks_on_grid(src, f"faults.{name}.start_s", start_s)
    w = _ticks_on_grid(src, f"faults.{name}.window_s", window_s)
    total = int(round(duration_s * 1000))
    room = 0 if name in NO_RECOVERY else RECOVERY_LIMIT_TICKS
    if s + w + room > total:
        raise _fail(src, f"faults.{name}.start_s", f"{start_s:g} s + window {window_s:g} s + "
                                                   f"{room / 1000:g} s for the recovery check do not fit "
                                                   f"a {mkey} of {duration_s:g} s")
    return FaultWindow(s, w)


def _run_settings(src: str, table: Any) -> RunSettings:
    if not isinstance(table, dict):
        raise _fail(src, "run", "expected a table")
    _known(src, "run", table, RUN_KEYS)
    d = RunSettings()
    rt = _number(src, "run.reply_timeout_s", table.get("reply_timeout_s", d.reply_timeout_s), lo=0.0, lo_open=True)
    to = _number(src, "run.timeout_s", table.get("timeout_s", d.timeout_s), lo=0.0, lo_open=True)
    tr = table.get("transport", d.transport)
    if tr not in TRANSPORTS:
        raise _fail(src, "run.transport", f"{tr!r}: expected one of {', '.join(TRANSPORTS)}")
    logs = table.get("logs", d.logs)
    if logs not in ("failed", "all"):
        raise _fail(src, "run.logs", f"{logs!r}: expected \"failed\" or \"all\"")
    return RunSettings(rt, to, tr, logs)


def _study_rule(v: str) -> float | None:
    """The offset of a "study", "study + X" or "study - X" rule, None for another string."""
    text = v.replace(" ", "")
    if not text.startswith("study"):
        return None
    rest = text[len("study"):]
    if not rest:
        return 0.0
    try:
        return float(rest) if rest[0] in "+-" else None
    except ValueError:
        return None


def study_change_pct(mode: str, metric: str, speed_m_s: float, path: Path = STUDY_DATA) -> tuple[float, float]:
    """(the tuning study's paired mean change of `mode` against the passive code in % of
    `metric`, the study speed it is from): the speed nearest `speed_m_s`."""
    import json

    try:
        changes = json.loads(path.read_text(encoding="utf-8"))["modes"][mode]["change_pct"]
        speed = min(changes, key=lambda s: abs(float(s) - speed_m_s))
        return float(changes[speed]["passive"][metric]["mean"]), float(speed)
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{path}: no measured change of {metric} for mode {mode!r} ({exc}); run `make tune`") from None


def resolve_bound(v: Any, key: str, mode: str, speed_m_s: float) -> float:
    if isinstance(v, str):
        offset = _study_rule(v)
        change, _ = study_change_pct(mode, STUDY_METRIC[key], speed_m_s)
        return change + (offset or 0.0)
    return float(v)


def _bound_value(src: str, key: str, v: Any) -> Any:
    if isinstance(v, str):
        if _study_rule(v) is None:
            raise _fail(src, key, f"{v!r}: expected a number of percent or \"study\", \"study + X\", \"study - X\" "
                                  f"(the shipped mode's measured change, tools/data/tune.json)")
        return v
    return _number(src, key, v, lo=-100.0)


def _bounds(src: str, table: Any) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise _fail(src, "bounds", "expected a table")
    _known(src, "bounds", table, BOUND_KEYS + DRIVE_MODES)
    out: dict[str, Any] = {}
    for k, v in table.items():
        if k in DRIVE_MODES:
            if not isinstance(v, dict):
                raise _fail(src, f"bounds.{k}", "expected a table ([bounds.<mode>])")
            _known(src, f"bounds.{k}", v, BOUND_KEYS)
            out[k] = {kk: _bound_value(src, f"bounds.{k}.{kk}", vv) for kk, vv in v.items()}
        else:
            out[k] = _bound_value(src, f"bounds.{k}", v)
    return out


def _constants_ref(src: str, key: str, v: Any, base: Path) -> str:
    if v in ("designed", "shipped"):
        return v
    if not isinstance(v, str) or not v.endswith(".py"):
        raise _fail(src, key, f"{v!r}: expected \"designed\" (a gain table designed for each parameter set), "
                              f"\"shipped\" (the committed firmware) or the path of a constants module (.py)")
    p = Path(v)
    p = p if p.is_absolute() else base / p
    from tools.firmware.constcheck import load_constants

    try:
        load_constants(p)
    except InputError as exc:
        raise _fail(src, key, str(exc)) from None
    return str(p.resolve())


def _matrix(src: str, i: int, m: Any, base: Path, faults: dict[str, dict], start: int) -> list[Scenario]:
    where = f"matrix[{i}]"
    if not isinstance(m, dict):
        raise _fail(src, where, "expected a table ([[matrix]])")
    _known(src, where, m, MATRIX_KEYS)
    for key in ("road", "speed_m_s", "duration_s", "seed_range"):
        if key not in m:
            raise _fail(src, f"{where}.{key}", "missing")

    def axis(key: str, default: Any) -> list:
        vals = _list(m.get(key, default))
        if not vals:
            raise _fail(src, f"{where}.{key}", "an empty list: expected at least one value")
        return vals

    modes = axis("mode", "inprocess")
    for v in modes:
        if v not in MODES:
            raise _fail(src, f"{where}.mode", f"{v!r}: expected one of {', '.join(MODES)}")
    roads = axis("road", None)
    for v in roads:
        if not isinstance(v, str) or v.upper() not in ROAD_CLASSES:
            raise _fail(src, f"{where}.road", f"{v!r}: outside the road classes the plant is valid for "
                                              f"({', '.join(ROAD_CLASSES)})")
    roads = [r.upper() for r in roads]
    speeds = [_number(src, f"{where}.speed_m_s", v) for v in axis("speed_m_s", None)]
    for v in speeds:
        if not SPEED_MIN_M_S <= v <= SPEED_MAX_M_S:
            raise _fail(src, f"{where}.speed_m_s", f"{v:g}: outside the speeds the firmware's gain table is "
                                                   f"designed for ({SPEED_MIN_M_S:g}..{SPEED_MAX_M_S:g} m/s)")
    durations = [_number(src, f"{where}.duration_s", v, lo=0.05, hi=600.0) for v in axis("duration_s", None)]
    for v in durations:
        if abs(v * 1000 - round(v * 1000)) > 1e-6:
            raise _fail(src, f"{where}.duration_s", f"{v!r}: expected whole milliseconds (control periods)")
    seeds = _seed_range(src, f"{where}.seed_range", m["seed_range"])
    volts = [_number(src, f"{where}.supercap_initial_v", v, lo=0.0, hi=10.8) for v in axis("supercap_initial_v", 6.0)]
    params = [_params_ref(src, f"{where}.params", v, base) for v in axis("params", "paper_table1")]
    policies = axis("policy", "lqg")
    for v in policies:
        if v not in FIRMWARE_POLICIES:
            raise _fail(src, f"{where}.policy", f"{v!r}: expected one of {', '.join(FIRMWARE_POLICIES)}")
    builds = axis("firmware", "py")
    for v in builds:
        if v not in BUILDS:
            raise _fail(src, f"{where}.firmware", f"{v!r}: expected one of {', '.join(BUILDS)}")
    names = axis("faults", "none")
    for v in names:
        if v not in FAULTS:
            raise _fail(src, f"{where}.faults", f"{v!r}: expected one of {', '.join(FAULTS)}")
        if v in WIRE_FAULTS and "inprocess" in modes:
            raise _fail(src, f"{where}.faults", f"{v!r} is a wire fault: it runs only in mode \"wire\" "
                                                f"(put it in a matrix whose mode is [\"wire\"])")
    constants = _constants_ref(src, f"{where}.firmware_constants", m.get("firmware_constants", "designed"), base)
    fmu, fmu_map = _plant_fmu_ref(src, where, m, base, modes)
    drive_modes = axis("drive_mode", "balanced")
    for v in drive_modes:
        if v not in DRIVE_MODES:
            raise _fail(src, f"{where}.drive_mode", f"{v!r}: expected one of {', '.join(DRIVE_MODES)}")
    windows = {(f, d): _window(src, f, faults, d, f"{where}.duration_s")
               for f in names if f != "none" for d in durations}
    out = []
    for mode, road, speed, dur, seed, v0, ps, pol, fw, fault, dm in itertools.product(
            modes, roads, speeds, durations, seeds, volts, params, policies, builds, names, drive_modes):
        win = windows.get((fault, dur))
        out.append(Scenario(start + len(out), mode, road, speed, dur, seed, v0, ps, pol, fw, fault,
                            win.start_tick if win else None, win.window_ticks if win else None, constants,
                            plant_fmu=fmu, fmu_map=fmu_map, drive_mode=dm))
    return out


def _plant_fmu_ref(src: str, where: str, m: dict, base: Path, modes: list) -> tuple[str, str]:
    """matrix.plant_fmu / fmu_map: paths (against the campaign file), the FMU opened and
    checked against its mapping now (hil.plant.fmu), wire mode only."""
    fmu, fmu_map = m.get("plant_fmu", ""), m.get("fmu_map", "")
    for key, v in (("plant_fmu", fmu), ("fmu_map", fmu_map)):
        if not isinstance(v, str):
            raise _fail(src, f"{where}.{key}", f"{v!r}: expected a path")
    if not fmu:
        if fmu_map:
            raise _fail(src, f"{where}.fmu_map", "only with plant_fmu")
        return "", ""
    if "inprocess" in modes:
        raise _fail(src, f"{where}.plant_fmu", "an FMU plant runs in the plant process: mode [\"wire\"] only")
    fmu, fmu_map = (str(p if p.is_absolute() else (base / p).resolve()) if v else ""
                    for v, p in ((v, Path(v)) for v in (fmu, fmu_map)))
    from hil.plant.fmu import open_plant_fmu
    try:
        open_plant_fmu(fmu, fmu_map or None).close()
    except InputError as exc:
        raise _fail(src, f"{where}.plant_fmu", str(exc)) from None
    return fmu, fmu_map


def load_campaign(path: str | Path) -> Campaign:
    """Read, check and expand a campaign file (CampaignFileError naming the key when it is bad)."""
    p = Path(path)
    src = str(p)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise CampaignFileError(f"{src}: cannot read the campaign file ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CampaignFileError(f"{src}: not a TOML file ({exc})") from None
    _known(src, "", data, TOP_KEYS)
    if data.get("schema") != SCHEMA:
        raise _fail(src, "schema", f"{data.get('schema')!r}: expected {SCHEMA!r}")
    if data.get("version") != VERSION:
        raise _fail(src, "version", f"{data.get('version')!r}: expected {VERSION}")
    name = data.get("name", p.stem)
    if not isinstance(name, str):
        raise _fail(src, "name", f"{name!r}: expected a string")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise _fail(src, "description", f"{description!r}: expected a string")
    run = _run_settings(src, data.get("run", {}))
    bounds = _bounds(src, data.get("bounds", {}))
    faults = _faults_table(src, data.get("faults", {}))
    matrices = data.get("matrix")
    if not isinstance(matrices, list) or not matrices:
        raise _fail(src, "matrix", "missing: expected at least one [[matrix]] table")
    base = p.resolve().parent
    scenarios: list[Scenario] = []
    for i, m in enumerate(matrices, 1):
        scenarios += _matrix(src, i, m, base, faults, len(scenarios))
    return Campaign(p, hashlib.sha256(raw).hexdigest(), name, description, run, bounds, tuple(scenarios))
