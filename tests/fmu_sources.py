"""FMUs that are not ours, built by the tests from C source: a linear quarter car (FMI 2.0
co-simulation, a vehicle model that knows nothing of our actuator) and a linear damper for the
bench mode. Each is C99 against the FMI 2.0 headers fmpy ships (fmpy/c-code), compiled with
gcc into binaries/linux64/<id>.so and zipped with its modelDescription.xml."""

from __future__ import annotations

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
QUARTER_CAR_C = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

enum { P_MS, P_MU, P_KS, P_CS, P_KT, P_FAIL, I_ZDOT, I_F, O_A2, O_A1, O_D, O_V, O_V2, O_V1, O_E, N_VARS };
static const double START[N_VARS] = { 320.0, 40.0, 13000.0, 500.0, 200000.0, 0.0, 0.0, 0.0 };

typedef struct { double v[N_VARS]; double x[4]; double t; const fmi2CallbackFunctions *cb; fmi2String name; } Car;

static void deriv(const Car *c, const double x[4], double dx[4], double *a2, double *a1) {
    const double *p = c->v;
    double g = p[I_F] - p[P_KS] * x[0] - p[P_CS] * (x[1] - x[3]);
    double acc2 = g / p[P_MS];
    double acc1 = (-g - p[P_KT] * x[2]) / p[P_MU];
    dx[0] = x[1] - x[3]; dx[1] = acc2; dx[2] = x[3] - p[I_ZDOT]; dx[3] = acc1;
    if (a2) *a2 = acc2;
    if (a1) *a1 = acc1;
}

static void outputs(Car *c) {
    double dx[4], a2, a1;
    deriv(c, c->x, dx, &a2, &a1);
    c->v[O_A2] = a2; c->v[O_A1] = a1; c->v[O_D] = c->x[0]; c->v[O_V] = c->x[1] - c->x[3];
    c->v[O_V2] = c->x[1]; c->v[O_V1] = c->x[3]; c->v[O_E] = c->x[2];
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean log) {
    (void)res; (void)visible; (void)log;
    if (type != fmi2CoSimulation || strcmp(guid, "{GUID}") != 0) return NULL;
    Car *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    memcpy(c->v, START, sizeof START);
    c->cb = cb; c->name = name;
    return c;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,
                               fmi2Real t1) {
    (void)td; (void)tol; (void)sd; (void)t1; ((Car *)c)->t = t0; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { outputs((Car *)c); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { Car *k = c; memcpy(k->v, START, sizeof START); memset(k->x, 0, sizeof k->x);
                                         k->t = 0.0; return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Car *k = c;
    for (size_t i = 0; i < n; i++) { if (vr[i] >= N_VARS) return fmi2Error; v[i] = k->v[vr[i]]; }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Car *k = c;
    for (size_t i = 0; i < n; i++) { if (vr[i] >= O_A2) return fmi2Error; k->v[vr[i]] = v[i]; }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set) {
    Car *k = c;
    (void)no_set;
    if (k->v[P_FAIL] > 0.0 && t + h > k->v[P_FAIL] + 1e-12) {
        if (k->cb && k->cb->logger)
            k->cb->logger(k->cb->componentEnvironment, k->name, fmi2Error, "logError",
                          "doStep at t = %g s: past fail_at_s", t);
        return fmi2Error;
    }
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
    k->t = t + h;
    outputs(k);
    return fmi2OK;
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


def build_fmu(out_dir: Path, model: str, c_source: str, variables) -> Path:
    """Compile `c_source` (with the unsupported functions appended) and zip the FMU."""
    out_dir = Path(out_dir)
    build = out_dir / f"{model}_build"
    (build / "binaries" / "linux64").mkdir(parents=True, exist_ok=True)
    (build / "sources").mkdir(exist_ok=True)
    src = build / "sources" / f"{model}.c"
    src.write_text(c_source.replace("{GUID}", GUID) + _UNSUPPORTED, encoding="utf-8")
    so = build / "binaries" / "linux64" / f"{model}.so"
    subprocess.run([GCC, "-std=c99", "-O2", "-Wall", "-Werror", "-fPIC", "-shared", f"-I{HEADERS}",
                    "-o", str(so), str(src), "-lm"], check=True, capture_output=True, text=True)
    (build / "modelDescription.xml").write_text(model_description(model, variables), encoding="utf-8")
    fmu = out_dir / f"{model}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(build.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(build).as_posix())
    return fmu


def build_quarter_car(out_dir: Path) -> Path:
    return build_fmu(out_dir, "linear_quarter_car", QUARTER_CAR_C, QUARTER_CAR_VARS)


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
    return build_fmu(out_dir, "linear_damper", DAMPER_C, DAMPER_VARS)
