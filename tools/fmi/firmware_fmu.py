"""`eha export-fmu firmware`: the C99 firmware tick as an FMI 3.0 co-simulation FMU, a virtual
ECU with its sources and an x86_64-linux binary, no Python at run time (docs/fmi.md).

The variables come from one list, VARIABLES: the modelDescription.xml and the C side
(eha_fw_fmu_vars.h: value references, start values, the get/set switches and the eha_step
call) are both generated from it, so an input the firmware gains (a drive mode) is one entry
here. The C wrapper is tools/fmi/eha_fw_fmu.c; the FMI functions it does not support are
generated from fmpy's copy of fmi3FunctionTypes.h, each with its own signature, answering
fmi3Error. The binary is compiled with gcc at export time with the C build's strict flags
(the Makefile's FW_CFLAGS: -ffp-contract=off keeps the arithmetic contract,
docs/firmware-arithmetic.md).
"""

from __future__ import annotations

import hashlib
import re
import shutil
import subprocess
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from eha_common.errors import InputError

HERE = Path(__file__).resolve().parent
REPO_C = HERE.parent.parent / "firmware_c"
WRAPPER = HERE / "eha_fw_fmu.c"
MODEL_IDENTIFIER = "eha_firmware"
FW_SOURCES = ("eha_controller.c", "eha_controller.h", "eha_firmware.h")
# the Makefile's FW_CFLAGS (the C build's strict flags), -O2 as `make c-lib`
CFLAGS = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Wconversion", "-Wdouble-promotion", "-Wshadow", "-Werror",
          "-ffp-contract=off", "-O2", "-fPIC", "-shared")


@dataclass(frozen=True)
class Variable:
    """One FMU variable. role: for an input, what it is in the eha_step call (adc_status,
    count (with its channel in EHA_ADC_* order), speed_status, speed_raw, mode_status, mode_raw); for an output or
    the parameter, the C expression over the Instance `s` it reads or the field it sets."""
    name: str
    causality: str            # parameter | input | output | independent
    type: str                 # Int32 | Float64 | Boolean
    role: str
    description: str
    start: int | None = None
    min: int | None = None
    max: int | None = None


_COUNT = dict(start=0, min=0, max=65535)
VARIABLES: tuple[Variable, ...] = (
    Variable("time", "independent", "Float64", "s->time_s", "simulated time, s"),
    Variable("policy", "parameter", "Int32", "policy", "0 LQG (passivity-clipped), 1 the paper's rule, 2 passive",
             start=0, min=0, max=2),
    Variable("adc_status", "input", "Int32", "adc_status",
             "the ADC read's HAL status: 0 HAL_OK (fresh), 1 HAL_STALE, 2 HAL_ERROR (any other: error)", start=2),
    Variable("adc_sprung_acc", "input", "Int32", "count:0", "ADC counts, sprung-mass accelerometer", **_COUNT),
    Variable("adc_unsprung_acc", "input", "Int32", "count:1", "ADC counts, unsprung-mass accelerometer", **_COUNT),
    Variable("adc_deflection", "input", "Int32", "count:2", "ADC counts, suspension deflection sensor", **_COUNT),
    Variable("adc_supercap_v", "input", "Int32", "count:3", "ADC counts, supercap bank voltage", **_COUNT),
    Variable("adc_gen_current", "input", "Int32", "count:4", "ADC counts, generator current", **_COUNT),
    Variable("speed_status", "input", "Int32", "speed_status", "the speed read's HAL status (as adc_status)", start=2),
    Variable("speed_raw", "input", "Int32", "speed_raw", "vehicle speed, 0.01 m/s", **_COUNT),
    Variable("mode_status", "input", "Int32", "mode_status",
             "the drive-mode read's HAL status (as adc_status): HAL_OK on a new EHA_VEHICLE frame, "
             "HAL_STALE (no news) between frames", start=1),
    Variable("mode_raw", "input", "Int32", "mode_raw", "the vehicle's DriveMode: 0 comfort, 1 balanced, 2 harvest",
             start=1, min=0, max=255),
    Variable("digipot_code", "output", "Int32", "s->ctl.digipot_code", "digital potentiometer code 0..255"),
    Variable("gate_a", "output", "Boolean", "s->ctl.gate_a", "MOSFET A (charge)"),
    Variable("gate_b", "output", "Boolean", "s->ctl.gate_b", "MOSFET B (discharge)"),
    Variable("em_state", "output", "Int32", "s->ctl.em_state", "energy manager state (EHA_EM_*)"),
    Variable("fault", "output", "Int32", "s->ctl.fault", "fault word (EHA_FAULT_* bits)"),
    Variable("speed_bin", "output", "Int32", "s->ctl.speed_bin", "active gain-table speed bin"),
    Variable("adc_clipped", "output", "Int32", "s->ctl.adc_clipped", "channels at their sensor's full scale (bits)"),
    Variable("drive_mode", "output", "Int32", "s->ctl.drive_mode", "the drive mode whose table the law uses"),
    Variable("mode_fading", "output", "Boolean", "s->ctl.mode_fading", "a mode switch's cross-fade is running"),
    Variable("mode_rejects", "output", "Int32", "s->ctl.mode_rejects", "ticks whose mode input was unusable"),
    Variable("force_cmd_n", "output", "Float64", "(double)s->ctl.force_cmd_n", "force command on the sprung mass, N"),
    Variable("estimate_deflection_m", "output", "Float64", "(double)s->ctl.estimate[0]", "estimate of x2 - x1, m"),
    Variable("estimate_sprung_velocity_m_s", "output", "Float64", "(double)s->ctl.estimate[1]", "estimate of x2', m/s"),
    Variable("estimate_tyre_deflection_m", "output", "Float64", "(double)s->ctl.estimate[2]", "estimate of x1 - z, m"),
    Variable("estimate_unsprung_velocity_m_s", "output", "Float64", "(double)s->ctl.estimate[3]",
             "estimate of x1', m/s"),
    Variable("estimate_road_m", "output", "Float64", "(double)s->ctl.estimate[4]", "estimate of z, m"),
)
INPUTS = tuple(v for v in VARIABLES if v.causality == "input")
OUTPUTS = tuple(v for v in VARIABLES if v.causality == "output")


def value_reference(v: Variable) -> int:
    return VARIABLES.index(v)


def _slot(v: Variable) -> str:
    return "SLOT_" + v.name.upper()


def token() -> str:
    """The instantiation token: a hash of the variable list and the firmware's sources."""
    h = hashlib.sha256(repr(VARIABLES).encode())
    for name in FW_SOURCES:
        h.update((REPO_C / name).read_bytes())
    h.update(WRAPPER.read_bytes())
    d = h.hexdigest()
    return f"{{{d[:8]}-{d[8:12]}-{d[12:16]}-{d[16:20]}-{d[20:32]}}}"


def render_slots_header() -> str:
    """eha_fw_fmu_slots.h: the token and the input slots (before the Instance struct)."""
    out = ["/* eha_fw_fmu_slots.h - generated by tools/fmi/firmware_fmu.py from VARIABLES; do not edit. */",
           f'#define EHA_FMU_TOKEN "{token()}"', f"#define EHA_FMU_N_IN {len(INPUTS)}", "enum {"]
    out += [f"    {_slot(v)} = {i}," for i, v in enumerate(INPUTS)] + ["};", ""]
    return "\n".join(out)


def render_vars_header() -> str:
    """eha_fw_fmu_vars.h: the code of the C side that depends on VARIABLES (after the struct)."""
    out = ["/* eha_fw_fmu_vars.h - generated by tools/fmi/firmware_fmu.py from VARIABLES; do not edit. */", ""]
    out += ["static void fmu_start_values(Instance *s) {"]
    out += [f"    s->{v.role} = {v.start};" for v in VARIABLES if v.causality == "parameter"]
    out += [f"    s->in[{_slot(v)}] = {v.start};" for v in INPUTS] + ["}", ""]
    out += ["static int fmu_set_int32(Instance *s, fmi3ValueReference vr, int32_t v) {", "    switch (vr) {"]
    for v in VARIABLES:
        if v.type != "Int32" or v.causality not in ("input", "parameter"):
            continue
        target = f"s->{v.role}" if v.causality == "parameter" else f"s->in[{_slot(v)}]"
        check = f"if (v < {v.min} || v > {v.max}) {{ return -1; }} " if v.min is not None else ""
        out.append(f"    case {value_reference(v)}: {check}{target} = v; return 0;   /* {v.name} */")
    out += ["    default: return -1;", "    }", "}", ""]
    for fmi_type, c_type, fn in (("Int32", "int32_t", "fmu_get_int32"), ("Float64", "double", "fmu_get_float64"),
                                 ("Boolean", "fmi3Boolean", "fmu_get_boolean")):
        out += [f"static int {fn}(const Instance *s, fmi3ValueReference vr, {c_type} *v) {{", "    switch (vr) {"]
        for v in VARIABLES:
            if v.type != fmi_type:
                continue
            if v.causality == "input":
                expr = f"s->in[{_slot(v)}]"
            elif v.causality == "parameter":
                expr = f"s->{v.role}"
            else:
                expr = v.role
            out.append(f"    case {value_reference(v)}: *v = ({c_type})({expr}); return 0;   /* {v.name} */")
        out += ["    default: return -1;", "    }", "}", ""]
    by_role = {v.role: v for v in INPUTS}
    counts = ", ".join(f"(uint16_t)s->in[{_slot(by_role[f'count:{i}'])}]" for i in range(5))
    out += ["/* one tick: the HAL's reads as the inputs give them */", "static void fmu_step(Instance *s) {",
            f"    const uint16_t counts[EHA_NCH] = {{{counts}}};",
            f"    (void)eha_step(&s->ctl, s->in[{_slot(by_role['adc_status'])}], counts, "
            f"s->in[{_slot(by_role['speed_status'])}], (uint16_t)s->in[{_slot(by_role['speed_raw'])}], "
            f"s->in[{_slot(by_role['mode_status'])}], (uint8_t)s->in[{_slot(by_role['mode_raw'])}]);", "}", ""]
    return "\n".join(out)


def render_unsupported(function_types: str, implemented: str) -> str:
    """The FMI 3.0 functions fmi3FunctionTypes.h declares that eha_fw_fmu.c does not define,
    each with the header's own signature, answering fmi3Error (NULL for an instantiation)."""
    out = ['/* generated by tools/fmi/firmware_fmu.py; do not edit. */', '#include "fmi3Functions.h"', ""]
    for ret, name, params in re.findall(r"typedef\s+(fmi3Status|fmi3Instance|void)\s+fmi3(\w+)TYPE\s*\(([^;]*)\);",
                                        function_types):
        fn = f"fmi3{name}"
        if re.search(rf"\b{fn}\(", implemented):
            continue
        args = [a.strip() for a in params.replace("\n", " ").split(",") if a.strip() and a.strip() != "void"]
        names = [re.search(r"(\w+)\s*(\[\s*\])?\s*$", a).group(1) for a in args]
        body = " ".join(f"(void){n};" for n in names)
        result = {"fmi3Status": "return fmi3Error;", "fmi3Instance": "return NULL;", "void": ""}[ret]
        out.append(f"{ret} {fn}({', '.join(args) or 'void'}) {{ {body} {result} }}")
    return "\n".join(out) + "\n"


def render_model_description() -> str:
    rows, structure = [], []
    for v in VARIABLES:
        attrs = [f'name="{v.name}"', f'valueReference="{value_reference(v)}"', f'causality="{v.causality}"',
                 f'description="{v.description}"']
        if v.causality == "parameter":
            attrs.append('variability="fixed"')
        elif v.causality in ("input", "output") and v.type != "Float64":
            attrs.append('variability="discrete"')
        if v.causality == "independent":
            attrs.append('variability="continuous"')
        for key in ("min", "max"):
            if getattr(v, key) is not None:
                attrs.append(f'{key}="{getattr(v, key)}"')
        if v.start is not None:
            attrs.append(f'start="{v.start}"')
        rows.append(f"    <{v.type} {' '.join(attrs)}/>")
        if v.causality == "output":
            structure.append(f'    <Output valueReference="{value_reference(v)}"/>')
    structure += [f'    <InitialUnknown valueReference="{value_reference(v)}"/>' for v in OUTPUTS]
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="eha_firmware" instantiationToken="{token()}"
    description="EHA suspension controller firmware (the C99 build): one doStep is one control period"
    generationTool="eha export-fmu firmware" variableNamingConvention="flat">
  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" canHandleVariableCommunicationStepSize="false"
      fixedInternalStepSize="1e-3" hasEventMode="false" canReturnEarlyAfterIntermediateUpdate="false"
      canGetAndSetFMUState="false" canSerializeFMUState="false" needsExecutionTool="false"/>
  <DefaultExperiment startTime="0" stepSize="1e-3"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
{chr(10).join(structure)}
  </ModelStructure>
</fmiModelDescription>
"""


def _build_description(files: list[str]) -> str:
    sources = "\n".join(f'      <SourceFile name="{f}"/>' for f in files if f.endswith(".c"))
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiBuildDescription fmiVersion="3.0">
  <BuildConfiguration modelIdentifier="{MODEL_IDENTIFIER}">
    <SourceFileSet language="C99" compiler="gcc" compilerOptions="-ffp-contract=off">
{sources}
    </SourceFileSet>
  </BuildConfiguration>
</fmiBuildDescription>
"""


def export_firmware_fmu(out: Path, cc: str | None = None) -> Path:
    """Generate, compile (gcc) and zip the firmware FMU at `out`."""
    import fmpy
    out = Path(out)
    if out.suffix != ".fmu":
        raise InputError(f"--out {out}: expected a file name ending in .fmu")
    cc = cc or shutil.which("gcc")
    if cc is None:
        raise InputError("eha export-fmu firmware: gcc not found (Debian package gcc, .ci/debian/test): the FMU's "
                         "binary is compiled from the C build's sources")
    headers = Path(fmpy.__file__).parent / "c-code"
    with tempfile.TemporaryDirectory(prefix="eha-fw-fmu-") as tmp:
        root = Path(tmp)
        src = root / "sources"
        src.mkdir()
        for name in FW_SOURCES:
            shutil.copy2(REPO_C / name, src / name)
        shutil.copy2(WRAPPER, src / WRAPPER.name)
        (src / "eha_fw_fmu_slots.h").write_text(render_slots_header(), encoding="utf-8")
        (src / "eha_fw_fmu_vars.h").write_text(render_vars_header(), encoding="utf-8")
        implemented = WRAPPER.read_text(encoding="utf-8")
        (src / "eha_fw_fmu_unsupported.c").write_text(
            render_unsupported((headers / "fmi3FunctionTypes.h").read_text(encoding="utf-8"), implemented),
            encoding="utf-8")
        files = sorted(p.name for p in src.iterdir())
        (src / "buildDescription.xml").write_text(_build_description(files), encoding="utf-8")
        binary = root / "binaries" / "x86_64-linux" / f"{MODEL_IDENTIFIER}.so"
        binary.parent.mkdir(parents=True)
        c_files = [str(src / f) for f in files if f.endswith(".c")]
        r = subprocess.run([cc, *CFLAGS, f"-I{src}", f"-I{headers}", "-o", str(binary), *c_files, "-lm"],
                           capture_output=True, text=True)
        if r.returncode != 0:
            raise InputError(f"eha export-fmu firmware: {cc} failed: {r.stderr.strip()[-2000:]}")
        (root / "modelDescription.xml").write_text(render_model_description(), encoding="utf-8")
        out.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
            for f in sorted(root.rglob("*")):
                if f.is_file():
                    z.write(f, f.relative_to(root).as_posix())
    return out
