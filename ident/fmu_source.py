"""The C source of the FMU (ident.fmu): the model's equations and the FMI 2.0 co-simulation API.

The equations are ident.ekf's generated forces and derivative (``forces_source``,
``param_deriv_source``: sim.mmg's term table, the coefficients an argument), translated to C by
ident.fmu_pyc; the constants (mass, inertia, propulsion) are in that code as the model file
gives them.  Around them, written here: the RK4 step of sim.integrate.rk4_step (the same
operations in the same order), the outputs of the session's state message
(app.training.protocol), and the FMI 2.0 functions for co-simulation.

The FMI types are declared here from the FMI 2.0 standard (section 2.1: fmi2TypesPlatform.h
"default", fmi2FunctionTypes.h), so the file compiles alone; compiled with
``-DACV_FMI2_HEADERS`` it includes the standard's ``fmi2Functions.h`` instead, and the compiler
checks every function against the standard's declarations (tests/test_ident_fmu.py does, with
the headers that FMPy ships).
"""
from __future__ import annotations

from .ekf import forces_source, param_deriv_source
from .fmu_pyc import function
from .fmu_variables import RUDDER_MAX_DEG, Variable, first

_TYPES = r"""
#ifdef ACV_FMI2_HEADERS
#include "fmi2Functions.h"
#else
#if defined(_WIN32)
#define FMI2_Export __declspec(dllexport)
#else
#define FMI2_Export __attribute__((visibility("default")))
#endif
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
#define fmi2True 1
#define fmi2False 0
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef void *(*fmi2CallbackAllocateMemory)(size_t, size_t);
typedef void (*fmi2CallbackFreeMemory)(void *);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment, fmi2Status);
typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocateMemory;
    fmi2CallbackFreeMemory freeMemory;
    fmi2StepFinished stepFinished;
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;
#endif
"""

_API = r"""
#define ACV_PI 3.141592653589793
#define ACV_DEG (ACV_PI / 180.0)
#define ACV_R2D (180.0 / ACV_PI)
#define ACV_KNOT (1852.0 / 3600.0)
#define ACV_MAX_SUBSTEPS 10000000.0

enum { MODE_INSTANTIATED, MODE_INIT, MODE_STEP, MODE_TERMINATED, MODE_ERROR };

typedef struct {
    double v[NV];          /* every variable, by value reference */
    double s[6];           /* x, y, psi, u, v, r (SI), sim.state order */
    double time;
    int mode;
    char *name;
    fmi2CallbackFunctions cb;
} Instance;

static void acv_log(Instance *m, fmi2Status st, const char *msg)
{
    if (m && m->cb.logger)
        m->cb.logger(m->cb.componentEnvironment, m->name ? m->name : "", st, st >= fmi2Error ? "logStatusError" : "logAll",
                     "%s", msg);
}

static double acv_clip(double a, double lo, double hi) { return a < lo ? lo : (a > hi ? hi : a); }

/* Python's float % 360.0 (result in [0, 360)), as app.training.protocol computes its angles */
static double acv_deg360(double d)
{
    double m = fmod(d, 360.0);
    if (m != 0.0) {
        if (m < 0.0) m += 360.0;
    } else {
        m = 0.0;
    }
    return m >= 360.0 ? 0.0 : m;
}

static void acv_state_from_parameters(Instance *m)
{
    m->s[0] = m->v[P0 + 0];
    m->s[1] = m->v[P0 + 1];
    m->s[2] = m->v[P0 + 2] * ACV_DEG;
    m->s[3] = m->v[P0 + 3];
    m->s[4] = m->v[P0 + 4];
    m->s[5] = m->v[P0 + 5] * ACV_DEG;
}

static void acv_outputs(Instance *m)
{
    const double psi = m->s[2], u = m->s[3], v = m->s[4], r = m->s[5];
    const double vn = u * cos(psi) - v * sin(psi), ve = u * sin(psi) + v * cos(psi);
    const double sog = hypot(vn, ve);
    m->v[0] = m->s[0];
    m->v[1] = m->s[1];
    m->v[2] = acv_deg360(psi * ACV_R2D);
    m->v[3] = u;
    m->v[4] = v;
    m->v[5] = r * ACV_R2D;
    m->v[6] = sog / ACV_KNOT;
    m->v[7] = sog > 1e-9 ? acv_deg360(atan2(ve, vn) * ACV_R2D) : acv_deg360(psi * ACV_R2D);
    m->v[8] = (u != 0.0 || v != 0.0) ? atan2(-v, u) * ACV_R2D : 0.0;
}

/* sim.integrate.rk4_step with the derivative in the state order (x, y, psi, u, v, r) */
static void acv_rate(const double *x, const double *c, const double *w, const double *th, double *k)
{
    double d[6];
    acv_deriv(x[3], x[4], x[5], x[2], c, w, th, d);     /* (u', v', r', psi', x', y') */
    k[0] = d[4]; k[1] = d[5]; k[2] = d[3]; k[3] = d[0]; k[4] = d[1]; k[5] = d[2];
}

static void acv_rk4(double *x, const double *c, const double *w, const double *th, double h)
{
    double k1[6], k2[6], k3[6], k4[6], xs[6];
    int i;
    const double h6 = h / 6.0;
    acv_rate(x, c, w, th, k1);
    for (i = 0; i < 6; i++) xs[i] = x[i] + 0.5 * h * k1[i];
    acv_rate(xs, c, w, th, k2);
    for (i = 0; i < 6; i++) xs[i] = x[i] + 0.5 * h * k2[i];
    acv_rate(xs, c, w, th, k3);
    for (i = 0; i < 6; i++) xs[i] = x[i] + h * k3[i];
    acv_rate(xs, c, w, th, k4);
    for (i = 0; i < 6; i++) x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

static Instance *acv_inst(fmi2Component c) { return (Instance *)c; }

FMI2_Export const char *fmi2GetTypesPlatform(void) { return "default"; }
FMI2_Export const char *fmi2GetVersion(void) { return "2.0"; }

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                           const fmi2String categories[])
{
    (void)loggingOn; (void)nCategories; (void)categories;
    return c ? fmi2OK : fmi2Error;
}

static void acv_defaults(Instance *m)
{
    int i;
    for (i = 0; i < NV; i++) m->v[i] = ACV_START[i];
    m->time = 0.0;
    m->mode = MODE_INSTANTIATED;
    acv_state_from_parameters(m);
    acv_outputs(m);
}

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                          fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Instance *m;
    size_t n;
    (void)fmuResourceLocation; (void)visible; (void)loggingOn;
    if (fmuType != fmi2CoSimulation || !fmuGUID || strcmp(fmuGUID, ACV_GUID) != 0) {
        if (functions && functions->logger)
            functions->logger(functions->componentEnvironment, instanceName ? instanceName : "", fmi2Error,
                              "logStatusError", "%s", fmuType != fmi2CoSimulation
                              ? "this FMU supports co-simulation only"
                              : "the GUID does not match this FMU's modelDescription.xml");
        return NULL;
    }
    m = (Instance *)calloc(1, sizeof(Instance));
    if (!m) return NULL;
    if (functions) m->cb = *functions;
    n = instanceName ? strlen(instanceName) : 0;
    m->name = (char *)calloc(n + 1, 1);
    if (!m->name) { free(m); return NULL; }
    if (n) memcpy(m->name, instanceName, n);
    acv_defaults(m);
    return m;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c)
{
    Instance *m = acv_inst(c);
    if (!m) return;
    free(m->name);
    free(m);
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                                           fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Instance *m = acv_inst(c);
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (!m || m->mode != MODE_INSTANTIATED) return fmi2Error;
    m->time = startTime;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    Instance *m = acv_inst(c);
    if (!m || m->mode != MODE_INSTANTIATED) return fmi2Error;
    m->mode = MODE_INIT;
    acv_state_from_parameters(m);
    acv_outputs(m);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Instance *m = acv_inst(c);
    const double h = m ? m->v[P0 + 6] : 0.0;
    if (!m || m->mode != MODE_INIT) return fmi2Error;
    if (!(h > 0.0) || !isfinite(h)) {
        acv_log(m, fmi2Error, "rk4_step_s must be a positive finite number of seconds");
        m->mode = MODE_ERROR;
        return fmi2Error;
    }
    acv_state_from_parameters(m);
    acv_outputs(m);
    m->mode = MODE_STEP;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component c)
{
    Instance *m = acv_inst(c);
    if (!m) return fmi2Error;
    m->mode = MODE_TERMINATED;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Reset(fmi2Component c)
{
    Instance *m = acv_inst(c);
    if (!m) return fmi2Error;
    acv_defaults(m);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Instance *m = acv_inst(c);
    size_t i;
    if (!m) return fmi2Error;
    if (nvr && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (vr[i] >= NV) {
            acv_log(m, fmi2Error, "fmi2GetReal: unknown value reference");
            return fmi2Error;
        }
        value[i] = m->v[vr[i]];
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    Instance *m = acv_inst(c);
    size_t i;
    if (!m) return fmi2Error;
    if (nvr && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (vr[i] < I0 || vr[i] >= NV) {
            acv_log(m, fmi2Error, "fmi2SetReal: not an input or a parameter (outputs cannot be set)");
            return fmi2Error;
        }
        if (vr[i] >= P0 && m->mode != MODE_INSTANTIATED && m->mode != MODE_INIT) {
            acv_log(m, fmi2Error, "fmi2SetReal: parameters are fixed after initialization");
            return fmi2Error;
        }
        if (!isfinite(value[i])) {
            acv_log(m, fmi2Error, "fmi2SetReal: the value is not a finite number");
            return fmi2Error;
        }
        m->v[vr[i]] = value[i];
    }
    if (m->mode == MODE_INSTANTIATED || m->mode == MODE_INIT) {
        acv_state_from_parameters(m);
        acv_outputs(m);
    }
    return fmi2OK;
}

#define ACV_NO_VARIABLES(TYPE, FN, CONST)                                                     \
    FMI2_Export fmi2Status FN(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, CONST TYPE value[]) \
    {                                                                                         \
        (void)vr; (void)value;                                                                \
        if (!c) return fmi2Error;                                                             \
        if (nvr) acv_log(acv_inst(c), fmi2Error, #FN ": this FMU has Real variables only");     \
        return nvr ? fmi2Error : fmi2OK;                                                      \
    }
ACV_NO_VARIABLES(fmi2Integer, fmi2GetInteger, )
ACV_NO_VARIABLES(fmi2Boolean, fmi2GetBoolean, )
ACV_NO_VARIABLES(fmi2String, fmi2GetString, )
ACV_NO_VARIABLES(fmi2Integer, fmi2SetInteger, const)
ACV_NO_VARIABLES(fmi2Boolean, fmi2SetBoolean, const)
ACV_NO_VARIABLES(fmi2String, fmi2SetString, const)

static fmi2Status acv_unsupported(fmi2Component c, const char *what)
{
    acv_log(acv_inst(c), fmi2Error, what);
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s)
{ (void)s; return acv_unsupported(c, "fmi2GetFMUstate: not supported (canGetAndSetFMUstate is false)"); }
FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s)
{ (void)s; return acv_unsupported(c, "fmi2SetFMUstate: not supported"); }
FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s)
{ (void)s; return acv_unsupported(c, "fmi2FreeFMUstate: not supported"); }
FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size)
{ (void)s; (void)size; return acv_unsupported(c, "fmi2SerializedFMUstateSize: not supported"); }
FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size)
{ (void)s; (void)b; (void)size; return acv_unsupported(c, "fmi2SerializeFMUstate: not supported"); }
FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s)
{ (void)b; (void)size; (void)s; return acv_unsupported(c, "fmi2DeSerializeFMUstate: not supported"); }
FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vu[], size_t nu,
                                                    const fmi2ValueReference vk[], size_t nk, const fmi2Real dvk[],
                                                    fmi2Real dvu[])
{
    (void)vu; (void)nu; (void)vk; (void)nk; (void)dvk; (void)dvu;
    return acv_unsupported(c, "fmi2GetDirectionalDerivative: not supported");
}
FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                                   const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return acv_unsupported(c, "fmi2SetRealInputDerivatives: not supported (inputs are held over a step)");
}
FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                                    const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return acv_unsupported(c, "fmi2GetRealOutputDerivatives: not supported");
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                                  fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Instance *m = acv_inst(c);
    double ctl[4], wind[2], nsub, hs;
    long k, n;
    int i;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!m) return fmi2Error;
    if (m->mode != MODE_STEP) {
        acv_log(m, fmi2Error, "fmi2DoStep: not initialized, terminated or failed before");
        return fmi2Error;
    }
    if (!(communicationStepSize >= 0.0) || !isfinite(communicationStepSize)) {
        acv_log(m, fmi2Error, "fmi2DoStep: the communication step size must be finite and not negative");
        return fmi2Error;
    }
    if (communicationStepSize == 0.0) return fmi2OK;
    nsub = ceil(communicationStepSize / m->v[P0 + 6] - 1e-9);
    if (nsub < 1.0) nsub = 1.0;
    if (nsub > ACV_MAX_SUBSTEPS) {
        acv_log(m, fmi2Error, "fmi2DoStep: the communication step needs more than 1e7 RK4 steps of rk4_step_s");
        return fmi2Error;
    }
    n = (long)nsub;
    hs = n == 1 ? communicationStepSize : communicationStepSize / (double)n;
    /* the inputs are held over the step (zero-order hold), as sim.integrate holds the actuators */
    ctl[0] = acv_clip(m->v[I0 + 0] * ACV_DEG, -RUDDER_MAX, RUDDER_MAX);
    ctl[1] = acv_clip(m->v[I0 + 1], -1.0, 1.0);
    ctl[2] = acv_clip(m->v[I0 + 2], -1.0, 1.0);
    ctl[3] = acv_clip(m->v[I0 + 3], -1.0, 1.0);
    wind[0] = m->v[I0 + 4];
    wind[1] = m->v[I0 + 5] * ACV_DEG;
    for (k = 0; k < n; k++) {
        acv_rk4(m->s, ctl, wind, &m->v[C0], hs);
        for (i = 0; i < 6; i++) {
            if (!isfinite(m->s[i])) {
                acv_log(m, fmi2Error, "fmi2DoStep: the simulation diverged (a state is not finite)");
                m->mode = MODE_ERROR;
                return fmi2Error;
            }
        }
    }
    m->time = currentCommunicationPoint + communicationStepSize;
    acv_outputs(m);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2CancelStep(fmi2Component c)
{ return acv_unsupported(c, "fmi2CancelStep: doStep is synchronous"); }

FMI2_Export fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{ (void)s; (void)value; return c ? fmi2Discard : fmi2Error; }

FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    Instance *m = acv_inst(c);
    if (!m || !value) return fmi2Error;
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = m->time;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{ (void)s; (void)value; return c ? fmi2Discard : fmi2Error; }

FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    if (!c || !value) return fmi2Error;
    if (s != fmi2Terminated) return fmi2Discard;
    *value = fmi2False;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{ (void)s; (void)value; return c ? fmi2Discard : fmi2Error; }
"""


def _c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def c_source(model, variables: list[Variable], guid: str, title: str) -> str:
    """The whole C file of the FMU of ``model`` (an sim.mmg.MMGModel)."""
    forces, n3 = function(forces_source(model), "fth", "acv_forces")
    deriv, n6 = function(param_deriv_source(model), "f", "acv_deriv", {"fth": ("acv_forces", n3)},
                         seq_args=("c", "w", "th"))
    if (n3, n6) != (3, 6):
        raise ValueError(f"generated model code returns {n3} forces and {n6} derivatives (expected 3 and 6)")
    c0 = first(variables, "parameter") + 7
    starts = ",\n    ".join(repr(float(v.start if v.start is not None else 0.0)) for v in variables)
    names = "\n".join(f"/* vr {v.vr:3d} {v.causality:9s} {v.name} [{v.unit}] */" for v in variables)
    head = (f"/* {title}\n   Generated by acv-trainer (ident.fmu) from the model's term table (sim.mmg) through\n"
            "   ident.ekf's generated forces; do not edit.  FMI 2.0 co-simulation.  Build (Linux):\n"
            "   cc -std=c99 -O2 -ffp-contract=off -fPIC -shared -o MODEL.so MODEL.c -lm\n*/\n"
            f"{names}\n#include <math.h>\n#include <stdlib.h>\n#include <string.h>\n")
    defs = (f"#define NV {len(variables)}\n#define I0 {first(variables, 'input')}\n"
            f"#define P0 {first(variables, 'parameter')}\n#define C0 {c0}\n"
            f"#define RUDDER_MAX ({RUDDER_MAX_DEG!r} * ACV_DEG)\n#define ACV_GUID {_c_string(guid)}\n")
    sgn = "" if "acv_sgn" not in forces + deriv else "static double acv_sgn(double a) { return a > 0.0 ? 1.0 : (a < 0.0 ? -1.0 : 0.0); }\n"
    return (head + _TYPES + "\n" + defs + f"static const double ACV_START[NV] = {{\n    {starts}\n}};\n\n"
            + sgn + "\n" + forces + "\n" + deriv + _API)
