"""FMUs that are not ours, built by the tests from C source: a linear quarter car (FMI 2.0
co-simulation, a vehicle model that knows nothing of our actuator) and a linear damper for the
bench mode. Each is C99 against the FMI 2.0 headers fmpy ships (fmpy/c-code), compiled with
gcc into binaries/linux64/<id>.so and zipped with its modelDescription.xml."""

from __future__ import annotations

import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import fmpy

GCC = shutil.which("gcc")
HEADERS = Path(fmpy.__file__).parent / "c-code"

# the FMI 2.0 functions every FMU exports; those a model does not support answer fmi2Error
_UNSUPPORTED = """
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[])
    { (void)c; (void)on; (void)n; (void)cat; return fmi2OK; }
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[])
    { (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[])
    { (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[])
    { (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[])
    { (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
    { (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[])
    { (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n)
    { (void)c; (void)s; (void)n; return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
    { (void)c; (void)s; (void)b; (void)n; return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
    { (void)c; (void)b; (void)n; (void)s; return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
    const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[])
    { (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz; return fmi2Error; }
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
    const fmi2Integer o[], const fmi2Real v[]) { (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
    const fmi2Integer o[], fmi2Real v[]) { (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error; }
fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v)
    { (void)c; (void)k; (void)v; return fmi2Discard; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v)
    { (void)c; (void)k; (void)v; return fmi2Discard; }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v)
    { (void)c; (void)k; (void)v; return fmi2Discard; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v)
    { (void)c; (void)k; (void)v; return fmi2Discard; }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v)
    { (void)c; (void)k; (void)v; return fmi2Discard; }
"""

# The linear quarter car of the paper's eq (1) without any actuator of its own: sprung mass
# ms on spring ks and viscous damper cs over the unsprung mass mu on the tyre kt; the damper
# force F (input, on the sprung mass, + up; -F on the unsprung) and the road's rate zdot
# (input) held over a step; states d = x2 - x1, v2, e = x1 - z, v1 integrated by RK4 with 4
# substeps per communication step. fail_at_s > 0: doStep fails from that time on (the
# failing-step test).
QUARTER_CAR_CORE = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>

enum { P_MS, P_MU, P_KS, P_CS, P_KT, P_FAIL, I_ZDOT, I_F, O_A2, O_A1, O_D, O_V, O_V2, O_V1, O_E, N_VARS };
static const double START[N_VARS] = { 320.0, 40.0, 13000.0, 500.0, 200000.0, 0.0, 0.0, 0.0 };

typedef struct { double v[N_VARS]; double x[4]; } Car;

static void deriv(const Car *c, const double x[4], double dx[4], double *a2, double *a1) {
    const double *p = c->v;
    double g = p[I_F] - p[P_KS] * x[0] - p[P_CS] * (x[1] - x[3]);
    double acc2 = g / p[P_MS];
    double acc1 = (-g - p[P_KT] * x[2]) / p[P_MU];
    dx[0] = x[1] - x[3]; dx[1] = acc2; dx[2] = x[3] - p[I_ZDOT]; dx[3] = acc1;
    if (a2) *a2 = acc2;
    if (a1) *a1 = acc1;
}

static void car_outputs(Car *c) {
    double dx[4], a2, a1;
    deriv(c, c->x, dx, &a2, &a1);
    c->v[O_A2] = a2; c->v[O_A1] = a1; c->v[O_D] = c->x[0]; c->v[O_V] = c->x[1] - c->x[3];
    c->v[O_V2] = c->x[1]; c->v[O_V1] = c->x[3]; c->v[O_E] = c->x[2];
}

static void car_reset(Car *c) { memcpy(c->v, START, sizeof START); memset(c->x, 0, sizeof c->x); }

/* one communication step [t, t + h): 0, or -1 past fail_at_s */
static int car_step(Car *k, double t, double h) {
    if (k->v[P_FAIL] > 0.0 && t + h > k->v[P_FAIL] + 1e-12) return -1;
    const int n = 4;
    double s = h / n;
    for (int j = 0; j < n; j++) {
        double k1[4], k2[4], k3[4], k4[4], y[4];
        deriv(k, k->x, k1, NULL, NULL);
        for (int i = 0; i < 4; i++) y[i] = k->x[i] + 0.5 * s * k1[i];
        deriv(k, y, k2, NULL, NULL);
        for (int i = 0; i < 4; i++) y[i] = k->x[i] + 0.5 * s * k2[i];
        deriv(k, y, k3, NULL, NULL);
        for (int i = 0; i < 4; i++) y[i] = k->x[i] + s * k3[i];
        deriv(k, y, k4, NULL, NULL);
        for (int i = 0; i < 4; i++) k->x[i] += s / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    car_outputs(k);
    return 0;
}

static int get_values(const Car *c, const unsigned int vr[], size_t n, double v[]) {
    for (size_t i = 0; i < n; i++) { if (vr[i] >= N_VARS) return -1; v[i] = c->v[vr[i]]; }
    return 0;
}
static int set_values(Car *c, const unsigned int vr[], size_t n, const double v[]) {
    for (size_t i = 0; i < n; i++) { if (vr[i] >= O_A2) return -1; c->v[vr[i]] = v[i]; }
    return 0;
}
"""

QUARTER_CAR_C = QUARTER_CAR_CORE + r"""
#include "fmi2Functions.h"

typedef struct { Car car; const fmi2CallbackFunctions *cb; fmi2String name; } Instance;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean log) {
    (void)res; (void)visible; (void)log;
    if (type != fmi2CoSimulation || strcmp(guid, "{GUID}") != 0) return NULL;
    Instance *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    car_reset(&c->car);
    c->cb = cb; c->name = name;
    return c;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,
                               fmi2Real t1) {
    (void)c; (void)td; (void)tol; (void)t0; (void)sd; (void)t1; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { car_outputs(&((Instance *)c)->car); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { car_reset(&((Instance *)c)->car); return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    return get_values(&((Instance *)c)->car, vr, n, v) ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    return set_values(&((Instance *)c)->car, vr, n, v) ? fmi2Error : fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set) {
    Instance *k = c;
    (void)no_set;
    if (car_step(&k->car, t, h) != 0) {
        if (k->cb && k->cb->logger)
            k->cb->logger(k->cb->componentEnvironment, k->name, fmi2Error, "logError",
                          "doStep at t = %g s: past fail_at_s", t);
        return fmi2Error;
    }
    return fmi2OK;
}
""" + _UNSUPPORTED

# The same car behind FMI 3.0: the functions a co-simulation host calls to run it (fmpy's
# FMU3Slave: instantiate, initialise, get/set Float64, doStep, terminate, free; fmpy resolves
# each function when it is first called)
QUARTER_CAR_FMI3_C = QUARTER_CAR_CORE + r"""
#include "fmi3Functions.h"

typedef struct { Car car; fmi3InstanceEnvironment env; fmi3LogMessageCallback log; } Instance;

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[]) {
    (void)c; (void)on; (void)n; (void)cat; return fmi3OK;
}
fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
    fmi3Boolean log, fmi3Boolean event_mode, fmi3Boolean early_return, const fmi3ValueReference req[], size_t n_req,
    fmi3InstanceEnvironment env, fmi3LogMessageCallback log_message, fmi3IntermediateUpdateCallback update) {
    (void)name; (void)res; (void)visible; (void)log; (void)early_return; (void)req; (void)n_req; (void)update;
    if (event_mode || strcmp(token, "{GUID}") != 0) return NULL;
    Instance *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    car_reset(&c->car);
    c->env = env; c->log = log_message;
    return c;
}
void fmi3FreeInstance(fmi3Instance c) { free(c); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0,
                                       fmi3Boolean sd, fmi3Float64 t1) {
    (void)c; (void)td; (void)tol; (void)t0; (void)sd; (void)t1; return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { car_outputs(&((Instance *)c)->car); return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { (void)c; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) { car_reset(&((Instance *)c)->car); return fmi3OK; }
fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    return (n != nv || get_values(&((Instance *)c)->car, vr, n, v)) ? fmi3Error : fmi3OK;
}
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[],
                          size_t nv) {
    return (n != nv || set_values(&((Instance *)c)->car, vr, n, v)) ? fmi3Error : fmi3OK;
}
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no_set, fmi3Boolean *event,
                      fmi3Boolean *terminate, fmi3Boolean *early, fmi3Float64 *last) {
    Instance *k = c;
    (void)no_set;
    *event = fmi3False; *terminate = fmi3False; *early = fmi3False; *last = t;
    if (car_step(&k->car, t, h) != 0) {
        if (k->log) k->log(k->env, fmi3Error, "logError", "doStep past fail_at_s");
        return fmi3Error;
    }
    *last = t + h;
    return fmi3OK;
}
"""

QUARTER_CAR_VARS = (  # name, causality, start or None, description (value references in order)
    ("ms", "parameter", 320.0, "sprung mass, kg"), ("mu", "parameter", 40.0, "unsprung mass, kg"),
    ("ks", "parameter", 13000.0, "suspension spring, N/m"), ("cs", "parameter", 500.0, "passive damping, N s/m"),
    ("kt", "parameter", 200000.0, "tyre stiffness, N/m"), ("fail_at_s", "parameter", 0.0, "doStep fails from then"),
    ("road_rate", "input", 0.0, "road height rate, m/s"), ("F_damper", "input", 0.0, "damper force on the body, N"),
    ("body_acc", "output", None, "m/s2"), ("wheel_acc", "output", None, "m/s2"),
    ("susp_travel", "output", None, "x2 - x1, m"), ("susp_rate", "output", None, "x2' - x1', m/s"),
    ("body_vel", "output", None, "m/s"), ("wheel_vel", "output", None, "m/s"),
    ("tyre_defl", "output", None, "x1 - z, m"))

GUID = "{8c4e810f-3df3-4a00-8276-176fa3c9f8a1}"


def model_description(model: str, variables) -> str:
    """An FMI 2.0 co-simulation modelDescription.xml of Real variables (value reference = position)."""
    rows, outs = [], []
    for i, (name, causality, start, desc) in enumerate(variables):
        if causality == "parameter":
            attrs = 'causality="parameter" variability="fixed" initial="exact"'
            real = f'<Real start="{start!r}"/>'
        elif causality == "input":
            attrs = 'causality="input" variability="continuous"'
            real = f'<Real start="{start!r}"/>'
        else:
            attrs = 'causality="output" variability="continuous" initial="calculated"'
            real = "<Real/>"
            outs.append(i + 1)
        rows.append(f'    <ScalarVariable name="{name}" valueReference="{i}" description="{desc}" {attrs}>'
                    f'{real}</ScalarVariable>')
    unknowns = "\n".join(f'      <Unknown index="{i}"/>' for i in outs)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{model}" guid="{GUID}" generationTool="tests/fmu_sources.py"
    variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{model}" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{unknowns}
    </Outputs>
    <InitialUnknowns>
{unknowns}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def model_description_fmi3(model: str, variables) -> str:
    """The same variables in an FMI 3.0 co-simulation modelDescription.xml (Float64)."""
    rows, outs = [], []
    for i, (name, causality, start, desc) in enumerate(variables):
        if causality == "parameter":
            attrs = f'causality="parameter" variability="fixed" start="{start!r}"'
        elif causality == "input":
            attrs = f'causality="input" start="{start!r}"'
        else:
            attrs = 'causality="output"'
            outs.append(i)
        rows.append(f'    <Float64 name="{name}" valueReference="{i}" description="{desc}" {attrs}/>')
    rows.append('    <Float64 name="time" valueReference="1000" causality="independent" variability="continuous"/>')
    structure = "\n".join([f'    <Output valueReference="{i}"/>' for i in outs]
                          + [f'    <InitialUnknown valueReference="{i}"/>' for i in outs])
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="{model}" instantiationToken="{GUID}"
    generationTool="tests/fmu_sources.py" variableNamingConvention="flat">
  <CoSimulation modelIdentifier="{model}" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
{structure}
  </ModelStructure>
</fmiModelDescription>
"""


def build_fmu(out_dir: Path, model: str, c_source: str, variables, fmi: str = "2.0") -> Path:
    """Compile `c_source` into the FMI version's binary folder and zip it with its source and
    modelDescription.xml into out_dir/<model>.fmu."""
    out_dir = Path(out_dir)
    build = out_dir / f"{model}_build"
    platform = "linux64" if fmi == "2.0" else "x86_64-linux"
    (build / "binaries" / platform).mkdir(parents=True, exist_ok=True)
    (build / "sources").mkdir(exist_ok=True)
    src = build / "sources" / f"{model}.c"
    src.write_text(c_source.replace("{GUID}", GUID), encoding="utf-8")
    sources = [src]
    if fmi != "2.0":
        sources.append(_fmi3_unsupported(build / "sources", c_source))
    so = build / "binaries" / platform / f"{model}.so"
    subprocess.run([GCC, "-std=c99", "-O2", "-Wall", "-Werror", "-fPIC", "-shared", f"-I{HEADERS}",
                    "-o", str(so), *map(str, sources), "-lm"], check=True, capture_output=True, text=True)
    md = model_description(model, variables) if fmi == "2.0" else model_description_fmi3(model, variables)
    (build / "modelDescription.xml").write_text(md, encoding="utf-8")
    fmu = out_dir / f"{model}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(build.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(build).as_posix())
    return fmu


def _fmi3_unsupported(where: Path, implemented: str) -> Path:
    """Every other function fmi3Functions.h declares (fmpy binds them all when it loads the
    binary), each answering fmi3Error (3), or NULL for the other instantiate functions. A file of
    its own, compiled without the FMI headers: the x86-64 System V convention leaves the
    arguments a caller passes to a function that takes none unread."""
    header = (HEADERS / "fmi3Functions.h").read_text(encoding="utf-8")
    names = re.findall(r"FMI3_Export\s+\w+TYPE\s+(fmi3\w+);", header)
    lines = ["/* the FMI 3.0 functions this model does not support */"]
    for name in names:
        if re.search(rf"\b{name}\(", implemented):
            continue
        if name.startswith("fmi3Instantiate"):
            lines.append(f"void *{name}(void) {{ return 0; }}")
        else:
            lines.append(f"int {name}(void) {{ return 3; }}")
    path = where / "unsupported.c"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def build_quarter_car(out_dir: Path, fmi: str = "2.0") -> Path:
    """The linear quarter car as an FMI 2.0 or 3.0 co-simulation FMU."""
    if fmi == "2.0":
        return build_fmu(out_dir, "linear_quarter_car", QUARTER_CAR_C, QUARTER_CAR_VARS)
    return build_fmu(out_dir, "linear_quarter_car_fmi3", QUARTER_CAR_FMI3_C, QUARTER_CAR_VARS, fmi="3.0")


QUARTER_CAR_MAP = """schema = "eha-fmu-map"
version = 1
coupling = "vehicle_only"
[inputs]
road_rate = "road_velocity_m_s"
F_damper = "damper_force_n"
[outputs]
body_acc = "sprung_acc_m_s2"
wheel_acc = "unsprung_acc_m_s2"
susp_travel = "suspension_deflection_m"
susp_rate = "suspension_velocity_m_s"
body_vel = "sprung_velocity_m_s"
wheel_vel = "unsprung_velocity_m_s"
tyre_defl = "tyre_deflection_m"
"""


# A linear damper with its spring on the vibration table (the bench mode's bench_damper
# coupling): force = k x + (c0 + kf / (R + r)) v on the load cell, current = ki v / (R + r)
# at the table's displacement x and velocity v and the load R (inputs held over the step);
# outputs at the step's end from the inputs of its start (no states).
DAMPER_C = r"""
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

enum { P_K, P_C0, P_KF, P_KI, P_R, I_X, I_V, I_R, O_F, O_I, N_VARS };
static const double START[N_VARS] = { 13000.0, 500.0, 30000.0, 10.0, 4.2, 0.0, 0.0, 4.0 };

typedef struct { double v[N_VARS]; } Damper;

static void outputs(Damper *d) {
    double *p = d->v, rt = p[I_R] + p[P_R];
    p[O_F] = p[P_K] * p[I_X] + (p[P_C0] + p[P_KF] / rt) * p[I_V];
    p[O_I] = p[P_KI] * (p[I_V] < 0 ? -p[I_V] : p[I_V]) / rt;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean log) {
    (void)name; (void)res; (void)cb; (void)visible; (void)log;
    if (type != fmi2CoSimulation || strcmp(guid, "{GUID}") != 0) return NULL;
    Damper *d = calloc(1, sizeof *d);
    if (d) memcpy(d->v, START, sizeof START);
    return d;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,
                               fmi2Real t1) {
    (void)c; (void)td; (void)tol; (void)t0; (void)sd; (void)t1; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { outputs((Damper *)c); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { memcpy(((Damper *)c)->v, START, sizeof START); return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Damper *d = c;
    outputs(d);
    for (size_t i = 0; i < n; i++) { if (vr[i] >= N_VARS) return fmi2Error; v[i] = d->v[vr[i]]; }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Damper *d = c;
    for (size_t i = 0; i < n; i++) { if (vr[i] >= O_F) return fmi2Error; d->v[vr[i]] = v[i]; }
    return fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set) {
    (void)c; (void)t; (void)h; (void)no_set; return fmi2OK;
}
"""

DAMPER_VARS = (
    ("k", "parameter", 13000.0, "spring, N/m"), ("c0", "parameter", 500.0, "viscous damping, N s/m"),
    ("kf", "parameter", 30000.0, "electrical damping x loop resistance, N s ohm/m"),
    ("ki", "parameter", 10.0, "current per velocity x loop resistance, A s ohm/m"),
    ("r_loop", "parameter", 4.2, "winding + circuit resistance, ohm"),
    ("x_table", "input", 0.0, "table displacement, m"), ("v_table", "input", 0.0, "table velocity, m/s"),
    ("R_load", "input", 4.0, "load resistance, ohm"),
    ("force", "output", None, "load cell force, N"), ("current", "output", None, "generator current, A"))

DAMPER_MAP = """schema = "eha-fmu-map"
version = 1
coupling = "bench_damper"
[inputs]
x_table = "table_displacement_m"
v_table = "table_velocity_m_s"
R_load = "load_resistance_ohm"
[outputs]
force = "force_n"
current = "current_a"
"""


def build_damper(out_dir: Path) -> Path:
    return build_fmu(out_dir, "linear_damper", DAMPER_C + _UNSUPPORTED, DAMPER_VARS)
