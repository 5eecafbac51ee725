"""The EHA controller's address map: what an A2L names and the slave serves (docs/xcp.md#the-address-map).

    amap, pages = eha_map(constants)     # the map and the calibration pages of one controller

Regions (fixed, every build; addresses are virtual, address extension 0):

    0x00010000  controller   the firmware's outputs and state after each tick (read-only)
    0x00011000  session      the session's tick index and link counters (read-only)
    0x00012000  epk          the EPK: which generated constants the reference page holds (text)
    0x00080000  calibration  segment 0, pages 0 (reference) and 1 (working): the characteristics

The slave's target is any object with `controller` (firmware_py or firmware_c Controller: both
have the attributes read here) and `session` (a hil.controller session, or None before one is
attached) and `xcp_stats` (the slave's own DAQ counters).

A new measurement or characteristic is one more Field here; addresses of existing ones never
move (an A2L a user keeps must stay valid): new fields go after the last one of their region.
"""

from __future__ import annotations

import hashlib

from firmware_py import constants as fw_constants
from firmware_py.calibration import reference
from firmware_py.controller import MODE_NAMES
from firmware_py.hal import ADC_CHANNELS, ADC_MAX_COUNT, DIGIPOT_CODE_MAX, DIGIPOT_CODE_MIN
from hil.xcp.calibration import Binding, Pages, Rule
from hil.xcp.memory import FLOAT32_MAX, IDENTICAL, AddressMap, Axis, Compu, Field, Region, layout

CONTROLLER_BASE = 0x0001_0000
SESSION_BASE = 0x0001_1000
EPK_BASE = 0x0001_2000
CALIBRATION_BASE = 0x0008_0000

ADC_SIGNALS = ("AdcSprungAcc", "AdcUnsprungAcc", "AdcDeflection", "AdcSupercapV", "AdcGenCurrent")
ADC_UNITS = ("m/s^2", "m/s^2", "m", "V", "A")
EST_SIGNALS = ("EstDeflection", "EstSprungVel", "EstTyreDeflection", "EstUnsprungVel", "EstRoad")
EST_UNITS = ("m", "m/s", "m", "m/s", "m")
EST_TEXT = ("suspension deflection x2 - x1", "sprung-mass velocity x2'", "tyre deflection x1 - z",
            "unsprung-mass velocity x1'", "road displacement z")

DRIVE_MODE_NAMES = tuple((v, name.upper()) for v, name in enumerate(MODE_NAMES))   # MODE_* values
EM_STATES = ((0, "EM_OFF"), (1, "EM_CHARGE"), (2, "EM_DEAD_TO_DISCHARGE"), (3, "EM_DISCHARGE"),
             (4, "EM_DEAD_TO_CHARGE"))


def _adc_compu(g, i: int) -> Compu:
    """The firmware's own conversion of channel i: value = (count - zero) * unit_per_count."""
    gain = float(g.ADC_UNIT_PER_COUNT[i])
    return Compu(f"CM_{ADC_SIGNALS[i]}", "linear", ADC_UNITS[i], a=gain, b=-float(g.ADC_ZERO_COUNT[i]) * gain)


def controller_fields(g) -> list[Field]:
    f = [Field(ADC_SIGNALS[i], 2 * i, "UWORD", f"ADC count of channel {i} as the firmware read it this tick "
               f"(the HAL's buffer; physical value by the firmware's calibration)", compu=_adc_compu(g, i))
         for i in range(ADC_CHANNELS)]
    speed = Compu("CM_Speed", "linear", "m/s", a=float(g.SPEED_M_S_PER_COUNT))
    ohm = Compu("CM_DigipotOhm", "linear", "Ohm", a=1.0 / float(g.DIGIPOT_CODE_PER_OHM), b=float(g.DIGIPOT_WIPER_OHM))
    f += [
        Field("VehicleSpeedRaw", 0x0A, "UWORD", "vehicle speed as the firmware read it (0.01 m/s counts)", compu=speed),
        Field("DigipotCode", 0x0C, "UBYTE", "digipot code the tick wrote (0: R_min .. 255: R_max)"),
        Field("GateA", 0x0D, "UBYTE", "MOSFET A (charge) gate the tick set"),
        Field("GateB", 0x0E, "UBYTE", "MOSFET B (discharge) gate the tick set"),
        Field("EmState", 0x0F, "UBYTE", "energy-manager state",
              compu=Compu("CM_EmState", "tab_verb", table=EM_STATES)),
        Field("FaultWord", 0x10, "UWORD", "fault word (FAULT_* bits, docs/firmware.md)"),
        Field("SpeedBin", 0x12, "UWORD", "gain-table bin in use"),
        Field("ForceCmd", 0x14, "FLOAT32_IEEE", "force the law asked the EHA for, on the sprung mass, + up",
              compu=Compu("CM_Newton", unit="N")),
    ]
    f += [Field(EST_SIGNALS[i], 0x18 + 4 * i, "FLOAT32_IEEE", f"estimated state {i}: {EST_TEXT[i]}",
                compu=Compu(f"CM_Est_{EST_UNITS[i].replace('/', '_per_')}", unit=EST_UNITS[i])) for i in range(5)]
    f += [Field("AdcClipped", 0x2C, "UBYTE", "CLIP_* bits: channels at their sensor's full scale this tick"),
          # the drive mode is a measurement: the vehicle frame selects it (docs/firmware.md#drive-modes)
          Field("DriveMode", 0x2D, "UBYTE", "drive mode whose regulator table the law uses",
                compu=Compu("CM_DriveMode", "tab_verb", table=DRIVE_MODE_NAMES)),
          Field("ModeFading", 0x2E, "UBYTE", "1 while a drive-mode switch's cross-fade runs"),
          Field("ModeRejects", 0x30, "UWORD", "ticks whose drive-mode input was unusable (saturating)"),
          # the same byte as DigipotCode, through the digipot's resistance: R = wiper + code / (codes per ohm)
          Field("LoadResistance", 0x0C, "UBYTE", "generator load resistance the digipot code sets", compu=ohm,
                alias=True)]
    return f


def _controller_reader(target) -> tuple:
    c = target.controller
    n = c.adc_counts
    e = c.estimate
    return (n[0], n[1], n[2], n[3], n[4], c.speed_buffer[0], c.digipot_code, 1 if c.gate_a else 0,
            1 if c.gate_b else 0, c.em_state, c.fault, c.speed_bin, c.force_cmd_n, e[0], e[1], e[2], e[3], e[4],
            c.adc_clipped, c.drive_mode, 1 if c.mode_fading else 0, c.mode_rejects)


SESSION_COUNTERS = (
    ("TickIndex", "the tick the values belong to (0 = the first tick of the session)"),
    ("ReplyTimeouts", "lockstep: ticks whose plant answer did not come within the reply timeout"),
    ("E2eErrors", "received frames that failed their E2E check (CRC)"),
    ("FrameErrors", "received frames that could not be decoded"),
    ("LateSensorFrames", "valid EHA_SENSOR_A frames that answered an earlier command"),
    ("SensorACounterErrors", "EHA_SENSOR_A alive-counter errors"),
    ("SensorBCounterErrors", "EHA_SENSOR_B alive-counter errors"),
    ("FramesTx", "frames the session sent"),
    ("FramesRx", "frames the session received"),
    ("XcpDaqOverruns", "DAQ samples the slave dropped because its send queue was full (real time)"),
)


def session_fields() -> list[Field]:
    return [Field(name, 4 * i, "ULONG", text) for i, (name, text) in enumerate(SESSION_COUNTERS)]


def _u32(v: int) -> int:
    return v & 0xFFFF_FFFF


def _session_reader(target) -> tuple:
    s = target.session
    stats = target.xcp_stats
    if s is None:
        return (stats.tick,) + (0,) * 8 + (_u32(stats.overruns),)
    st, hal, tr = s.stats, s.hal, s.transport.stats
    return (_u32(stats.tick), _u32(st.reply_timeouts), _u32(st.e2e_errors), _u32(st.frame_errors),
            _u32(hal.late_frames), _u32(hal.check_a.errors), _u32(hal.check_b.errors), _u32(tr.tx_frames),
            _u32(tr.rx_frames), _u32(stats.overruns))


# -- the calibration segment --------------------------------------------------------------------
VOLT = Compu("CM_Volt", unit="V")
TICKS = Compu("CM_Ticks", unit="tick")
SPEED_AXIS_NAME = "speed"


def _speed_axis(g) -> Axis:
    return Axis(SPEED_AXIS_NAME, int(g.GT_BINS), float(g.GT_SPEED0_M_S), float(g.GT_SPEED_STEP_M_S), "m/s")


def _index_axis(name: str, n: int) -> Axis:
    return Axis(name, n, 0.0, 1.0)


# (name, constant, A2L type, kind, dims innermost first, compu, limits (None: the type's), text)
def calibration_items(g) -> list[tuple]:
    v_hard = float(g.EM_OV_HARD_V)
    nb, ns, nm = int(g.GT_BINS), int(g.GT_SUBSETS), int(g.MODE_COUNT)
    adc = (0, ADC_MAX_COUNT)
    return [
        # the energy manager's thresholds: within 0 V and the bank's rating (EM_OV_HARD_V)
        ("EM_CHARGE_AT_V", "FLOAT32_IEEE", "VALUE", (1,), VOLT, (0.0, v_hard),
         "energy manager: back to charging (MOSFET A) when the bank falls to this voltage"),
        ("EM_DISCHARGE_AT_V", "FLOAT32_IEEE", "VALUE", (1,), VOLT, (0.0, v_hard),
         "energy manager: discharge to the battery (MOSFET B) from this bank voltage"),
        ("EM_OV_CUT_V", "FLOAT32_IEEE", "VALUE", (1,), VOLT, (0.0, v_hard),
         "over-voltage fault at or above this terminal voltage"),
        ("EM_OV_RECOVER_V", "FLOAT32_IEEE", "VALUE", (1,), VOLT, (0.0, v_hard),
         "over-voltage fault clears below this bank voltage"),
        ("EM_OV_HARD_V", "FLOAT32_IEEE", "VALUE", (1,), VOLT, (v_hard, v_hard),
         "the bank's rating: no charging at or above it (a hardware figure, not tuned)"),
        # dead time >= 1: the interlock needs one tick with both gates off (the firmware refuses 0)
        ("EM_DEAD_TICKS", "SLONG", "VALUE", (1,), TICKS, (1.0, 1000.0),
         "both gates off for this many ticks between A and B"),
        ("EM_DEBOUNCE_TICKS", "SLONG", "VALUE", (1,), TICKS, (0.0, 1000.0),
         "a threshold must be crossed for this many ticks"),
        ("FAULT_STALE_TICKS", "SLONG", "VALUE", (1,), TICKS, (1.0, 1000.0),
         "an input stale for more than this many ticks is a fault"),
        ("FAULT_RECOVER_TICKS", "SLONG", "VALUE", (1,), TICKS, (1.0, 60000.0),
         "a fault bit clears after this many ticks without its condition"),
        ("V_GUARD_M_S", "FLOAT32_IEEE", "VALUE", (1,), Compu("CM_MeterPerSecond", unit="m/s"), (0.001, 1.0),
         "the law's guard: below it the relative velocity used is this one"),
        ("DIGIPOT_PASSIVE_CODE", "UBYTE", "VALUE", (1,), IDENTICAL, (float(DIGIPOT_CODE_MIN), float(DIGIPOT_CODE_MAX)),
         "the passive digipot code (safe state and POLICY_PASSIVE)"),
        ("EST_MAX_RESIDUAL_M", "FLOAT32_IEEE", "VALUE", (1,), Compu("CM_Meter", unit="m"), (0.0001, 1.0),
         "estimator: a deflection residual above this counts toward the estimator fault"),
        ("EST_RESIDUAL_TICKS", "SLONG", "VALUE", (1,), TICKS, (1.0, 60000.0),
         "estimator: this many consecutive large residuals are a fault"),
        ("EST_LIMITS", "FLOAT32_IEEE", "VAL_BLK", (5,), IDENTICAL, (0.0, FLOAT32_MAX),
         "estimator: bound of each state (m, m/s, m, m/s, m)"),
        ("ADC_ZERO_COUNT", "FLOAT32_IEEE", "VAL_BLK", (ADC_CHANNELS,), IDENTICAL, (0.0, float(ADC_MAX_COUNT)),
         "per channel: the count that reads 0"),
        ("ADC_UNIT_PER_COUNT", "FLOAT32_IEEE", "VAL_BLK", (ADC_CHANNELS,), IDENTICAL, None,
         "per channel: engineering unit per count"),
        ("ADC_VALID_MIN", "SLONG", "VAL_BLK", (ADC_CHANNELS,), IDENTICAL, adc, "per channel: lowest valid count"),
        ("ADC_VALID_MAX", "SLONG", "VAL_BLK", (ADC_CHANNELS,), IDENTICAL, adc, "per channel: highest valid count"),
        ("ADC_CLIP_MIN", "SLONG", "VAL_BLK", (ADC_CHANNELS,), IDENTICAL, (-1.0, float(ADC_MAX_COUNT)),
         "per channel: at or below it the sensor reads its full scale (-1: never)"),
        ("ADC_CLIP_MAX", "SLONG", "VAL_BLK", (ADC_CHANNELS,), IDENTICAL, adc,
         "per channel: at or above it the sensor reads its full scale"),
        ("ADC_STUCK_TICKS", "SLONG", "VAL_BLK", (ADC_CHANNELS,), TICKS, (0.0, 60000.0),
         "per channel: the same count for this many ticks is a stuck sensor (0: no check)"),
        # the gain tables by speed (docs/firmware.md): one bin per speed of the uniform grid
        ("GT_MODE_K", "FLOAT32_IEEE", "CUBOID", (5, nb, nm), IDENTICAL, None,
         "LQR gain K [mode][bin][state] of each drive mode by speed bin (F = -K x)"),
        ("GT_BD", "FLOAT32_IEEE", "MAP", (5, nb), IDENTICAL, None, "discrete input matrix Bd by speed bin"),
        ("GT_AD", "FLOAT32_IEEE", "CUBOID", (5, 5, nb), IDENTICAL, None,
         "discrete state matrix Ad [bin][row][column] by speed bin"),
        ("GT_NF", "FLOAT32_IEEE", "CUBOID", (5, ns, nb), IDENTICAL, None,
         "Kalman input column per measurement subset and speed bin"),
        ("GT_M", "FLOAT32_IEEE", "VAL_BLK", (25, ns, nb), IDENTICAL, None,
         "Kalman state update (5 x 5, row-major) per measurement subset and speed bin"),
        ("GT_L", "FLOAT32_IEEE", "VAL_BLK", (15, ns, nb), IDENTICAL, None,
         "Kalman gain L (5 x 3, row-major) per measurement subset and speed bin"),
    ]


def _axes(g, kind: str, dims: tuple[int, ...]) -> tuple[Axis, ...]:
    if kind == "MAP":
        return (_index_axis("state", dims[0]), _speed_axis(g))
    if kind == "CUBOID" and dims[2] != int(g.GT_BINS):
        return (_index_axis("state", dims[0]), _speed_axis(g), _index_axis("mode", dims[2]))
    if kind == "CUBOID":
        inner = "column" if dims[1] == dims[0] else "state"
        middle = "row" if dims[1] == dims[0] else "subset"
        return (_index_axis(inner, dims[0]), _index_axis(middle, dims[1]), _speed_axis(g))
    return ()


def calibration_fields(g) -> list[Field]:
    """The characteristics at the offsets of the firmware's calibration structure
    (firmware_py.calibration, C eha_cal_t): the segment is that structure byte for byte."""
    cal = reference(g)
    items = calibration_items(g)
    names = [name.lower() for name, *_ in items]
    if names != [name for name, _code, _n in cal.layout]:
        raise ValueError(f"the calibration segment's characteristics {names} are not the firmware's calibration "
                         f"structure {[n for n, _c, _k in cal.layout]}")
    out = []
    for name, dtype, kind, dims, compu, limits, text in items:
        out.append(Field(name, cal.offset[name.lower()], dtype, text, kind=kind, dims=dims, compu=compu,
                         limits=limits, axes=_axes(g, kind, dims)))
    return out


def reference_page(fields: list[Field], g) -> bytes:
    """The flash image: every characteristic packed from the generated constants (float32 as
    the firmware stores them)."""
    st = layout(fields)
    flat: list = []
    for f in sorted(fields, key=lambda f: f.offset):
        v = getattr(g, f.name)
        vals = list(v) if isinstance(v, (tuple, list)) else [v]
        if len(vals) != f.count:
            raise ValueError(f"{f.name}: {len(vals)} values in the constants, the map has {f.count}")
        flat += [float(x) if f.dtype == "FLOAT32_IEEE" else int(x) for x in vals]
    return st.pack(*flat)


def _rules() -> tuple[Rule, ...]:
    def one(v, name):
        return v[name][0]

    return (
        Rule("EM_CHARGE_AT_V < EM_DISCHARGE_AT_V < EM_OV_CUT_V <= EM_OV_HARD_V",
             lambda v: one(v, "EM_CHARGE_AT_V") < one(v, "EM_DISCHARGE_AT_V") < one(v, "EM_OV_CUT_V")
             <= one(v, "EM_OV_HARD_V")),
        Rule("EM_OV_RECOVER_V < EM_OV_CUT_V", lambda v: one(v, "EM_OV_RECOVER_V") < one(v, "EM_OV_CUT_V")),
        Rule("ADC_VALID_MIN < ADC_VALID_MAX on every channel",
             lambda v: all(a < b for a, b in zip(v["ADC_VALID_MIN"], v["ADC_VALID_MAX"]))),
    )


EHA_RULES = _rules()


def epk_text(g) -> str:
    """The EPK (the A2L's ECU program identifier, also at ADDR_EPK): the hashes of the parameter
    set, calibration and design the constants were generated from, which both builds share, and
    of the calibration structure's layout (its fields, types and sizes: an A2L of another
    layout has another EPK)."""
    layout = hashlib.sha256(repr(reference(g).layout).encode("ascii")).hexdigest()[:8]
    return f"EHA params {g.PARAM_HASH} calibration {g.CALIBRATION_HASH} design {g.DESIGN_HASH} layout {layout}"


def eha_map(g=fw_constants, binding: Binding | None = None) -> tuple[AddressMap, Pages]:
    """The map and the calibration pages for a controller built from constants module `g`."""
    cal_fields = calibration_fields(g)
    epk = tuple(epk_text(g).encode("ascii"))
    cal = Region("calibration", CALIBRATION_BASE, cal_fields, writable=True)
    amap = AddressMap([Region("controller", CONTROLLER_BASE, controller_fields(g), reader=_controller_reader),
                       Region("session", SESSION_BASE, session_fields(), reader=_session_reader),
                       Region("epk", EPK_BASE, [Field("EPK", 0, "UBYTE", "ECU program identifier", kind="EPK",
                                                      dims=(len(epk),))], reader=lambda _t: epk, live=False),
                       cal])
    pages = Pages(cal, reference_page(cal_fields, g), binding=binding, rules=EHA_RULES)
    return amap, pages
