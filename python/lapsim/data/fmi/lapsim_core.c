/* lapsim FMU runtime: variables, modes, Model Exchange evaluation and the Co-Simulation
 * solver, shared by the FMI 2.0 and FMI 3.0 adapters. See lapsim_core.h.
 *
 * All variables are Float64 and live in one array indexed by value reference, laid out by
 * the generated lapsim_model.h: time, parameters, inputs, states, outputs, derivatives,
 * event indicators. A reference outside that array is an error, never a read or write.
 */
#include "lapsim_core.h"
#include "lapsim_model.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ISO C has no zero-length arrays: a model without inputs still gets one slot. */
#define LSM_DIM(n) ((n) > 0 ? (n) : 1)

enum {
    MODE_INSTANTIATED = 1, MODE_INITIALIZATION = 2, MODE_EVENT = 4, MODE_CONTINUOUS = 8,
    MODE_STEP = 16, MODE_TERMINATED = 32, MODE_ERROR = 64
};

/* Zero crossings located in one doStep before the solver stops locating them: a value
 * sliding along a switching surface would otherwise stall the step. */
#define LSM_MAX_EVENTS_PER_STEP 1000
#define LSM_DEFAULT_RTOL 1e-8
#define LSM_FIRST_STEP 1e-3
#define LSM_STATE_MAGIC 0x4c534d31UL /* "LSM1" */

/* Everything an FMU state holds: the variables and the solver's step-size memory. */
typedef struct {
    double values[LSM_NVR];
    double step_guess;
    double rtol;
} lsm_data;

struct lsm_instance {
    lsm_data data;
    int mode;
    int dirty; /* outputs, derivatives and indicators are stale */
    lsm_interface kind;
    char name[128];
    lsm_log_function log;
    void *environment;
    int logging_on;
    /* CasADi work space */
    const double *arg[LSM_DIM(LSM_SZ_ARG)];
    double *res[LSM_DIM(LSM_SZ_RES)];
    long iw[LSM_DIM(LSM_SZ_IW)];
    double w[LSM_DIM(LSM_SZ_W)];
    /* Runge-Kutta stages and scratch */
    double k[7][LSM_DIM(LSM_NX)];
    double x_trial[LSM_DIM(LSM_NX)];
    double x_event[LSM_DIM(LSM_NX)];
    double z_start[LSM_DIM(LSM_NZ)];
    double z_trial[LSM_DIM(LSM_NZ)];
    double y_scratch[LSM_DIM(LSM_NY)];
    double checks[LSM_DIM(LSM_NCHECK)];
};

size_t lsm_number_of_states(void) { return LSM_NX; }
size_t lsm_number_of_event_indicators(void) { return LSM_NZ; }
const char *lsm_instantiation_token(void) { return LSM_TOKEN; }

static void lsm_log(lsm_instance *inst, lsm_status status, const char *category, const char *format, ...) {
    char message[512];
    va_list args;
    if (inst == NULL || inst->log == NULL) return;
    if (status < LSM_ERROR && !inst->logging_on) return;
    va_start(args, format);
    vsnprintf(message, sizeof message, format, args);
    va_end(args);
    inst->log(inst->environment, inst->name, (int)status, category, message);
}

void lsm_log_error(lsm_instance *inst, const char *function, const char *message) {
    lsm_log(inst, LSM_ERROR, "logStatusError", "%s: %s", function, message);
}

static lsm_status lsm_fail(lsm_instance *inst, const char *function, const char *message) {
    lsm_log_error(inst, function, message);
    return LSM_ERROR;
}

/* Illegal call sequence: the instance cannot be trusted afterwards. */
static lsm_status lsm_check_mode(lsm_instance *inst, const char *function, int allowed) {
    if (inst == NULL) return LSM_ERROR;
    if (inst->mode & allowed) return LSM_OK;
    lsm_log(inst, LSM_ERROR, "logStatusError", "%s: not allowed in the current state of the FMU", function);
    if (inst->mode != MODE_TERMINATED) inst->mode = MODE_ERROR;
    return LSM_ERROR;
}

static void lsm_start_values(lsm_instance *inst) {
    memcpy(inst->data.values, lsm_start, sizeof inst->data.values);
    inst->data.step_guess = LSM_FIRST_STEP;
    inst->data.rtol = LSM_DEFAULT_RTOL;
    inst->dirty = 1;
}

lsm_instance *lsm_instantiate(const char *instance_name, const char *token, lsm_interface kind,
                              lsm_log_function log, void *environment, int logging_on) {
    lsm_instance *inst = (lsm_instance *)calloc(1, sizeof(lsm_instance));
    if (inst == NULL) return NULL;
    inst->log = log;
    inst->environment = environment;
    inst->logging_on = logging_on;
    inst->kind = kind;
    if (instance_name != NULL) {
        strncpy(inst->name, instance_name, sizeof inst->name - 1);
    }
    if (token == NULL || strcmp(token, LSM_TOKEN) != 0) {
        lsm_log(inst, LSM_ERROR, "logStatusError",
                "instantiate: instantiation token/GUID %s does not match %s: the binary and the model "
                "description come from different builds", token ? token : "(null)", LSM_TOKEN);
        free(inst);
        return NULL;
    }
    lsm_start_values(inst);
    inst->mode = MODE_INSTANTIATED;
    return inst;
}

void lsm_free(lsm_instance *inst) { free(inst); }

void *lsm_environment(const lsm_instance *inst) { return inst != NULL ? inst->environment : NULL; }

void lsm_set_logging(lsm_instance *inst, int logging_on) {
    if (inst != NULL) inst->logging_on = logging_on;
}

/* Evaluate der(x), outputs and event indicators at states x into the given arrays. */
static int lsm_eval_at(lsm_instance *inst, const double *x, double *dx, double *y, double *z) {
    int i;
    for (i = 0; i < LSM_DIM(LSM_SZ_ARG); i++) inst->arg[i] = NULL;
    for (i = 0; i < LSM_DIM(LSM_SZ_RES); i++) inst->res[i] = NULL;
    inst->arg[0] = x;
    inst->arg[1] = inst->data.values + LSM_VR_U;
    inst->arg[2] = inst->data.values + LSM_VR_P;
    inst->res[0] = dx;
    inst->res[1] = y;
    inst->res[2] = z;
    return lsm_model_eval(inst->arg, inst->res, inst->iw, inst->w, 0);
}

/* The Modelica asserts on parameters: an error naming the first that fails. */
static lsm_status lsm_check_parameters(lsm_instance *inst, const char *function) {
    size_t i;
    int j;
    if (LSM_NCHECK == 0) return LSM_OK;
    for (j = 0; j < LSM_DIM(LSM_SZ_RES); j++) inst->res[j] = NULL;
    inst->arg[0] = inst->data.values + LSM_VR_X;
    inst->arg[1] = inst->data.values + LSM_VR_U;
    inst->arg[2] = inst->data.values + LSM_VR_P;
    inst->res[3] = inst->checks;
    if (lsm_model_eval(inst->arg, inst->res, inst->iw, inst->w, 0) != 0) return lsm_fail(inst, function, "model evaluation failed");
    for (i = 0; i < LSM_NCHECK; i++) {
        if (!(inst->checks[i] > 0.5)) {
            lsm_log(inst, LSM_ERROR, "logStatusError", "%s: assertion failed: %s", function, lsm_check_messages[i]);
            return LSM_ERROR;
        }
    }
    return LSM_OK;
}

static lsm_status lsm_evaluate(lsm_instance *inst, const char *function) {
    double *v = inst->data.values;
    if (!inst->dirty) return LSM_OK;
    if (lsm_eval_at(inst, v + LSM_VR_X, v + LSM_VR_DX, v + LSM_VR_Y, v + LSM_VR_Z) != 0) {
        return lsm_fail(inst, function, "model evaluation failed");
    }
    inst->dirty = 0;
    return LSM_OK;
}

lsm_status lsm_setup(lsm_instance *inst, double tolerance, double start_time) {
    if (lsm_check_mode(inst, "setupExperiment", MODE_INSTANTIATED) != LSM_OK) return LSM_ERROR;
    if (!(tolerance <= 0.0) && !(tolerance > 0.0 && tolerance < 1.0)) {
        return lsm_fail(inst, "setupExperiment", "tolerance must be a number in (0, 1)");
    }
    if (!isfinite(start_time)) return lsm_fail(inst, "setupExperiment", "start time must be finite");
    if (tolerance > 0.0) inst->data.rtol = tolerance;
    inst->data.values[LSM_VR_TIME] = start_time;
    return LSM_OK;
}

lsm_status lsm_enter_initialization(lsm_instance *inst) {
    if (lsm_check_mode(inst, "enterInitializationMode", MODE_INSTANTIATED) != LSM_OK) return LSM_ERROR;
    inst->mode = MODE_INITIALIZATION;
    return LSM_OK;
}

lsm_status lsm_exit_initialization(lsm_instance *inst) {
    if (lsm_check_mode(inst, "exitInitializationMode", MODE_INITIALIZATION) != LSM_OK) return LSM_ERROR;
    if (lsm_check_parameters(inst, "exitInitializationMode") != LSM_OK) return LSM_ERROR;
    if (lsm_evaluate(inst, "exitInitializationMode") != LSM_OK) return LSM_ERROR;
    /* ME continues in event mode; CS (no event mode offered) goes straight to step mode. */
    inst->mode = inst->kind == LSM_MODEL_EXCHANGE ? MODE_EVENT : MODE_STEP;
    return LSM_OK;
}

lsm_status lsm_enter_event_mode(lsm_instance *inst) {
    if (lsm_check_mode(inst, "enterEventMode", MODE_EVENT | MODE_CONTINUOUS) != LSM_OK) return LSM_ERROR;
    if (inst->kind != LSM_MODEL_EXCHANGE) return lsm_fail(inst, "enterEventMode", "event mode is not offered in co-simulation");
    inst->mode = MODE_EVENT;
    return LSM_OK;
}

/* The model is purely continuous: an event changes no discrete state. */
lsm_status lsm_update_discrete_states(lsm_instance *inst) {
    if (lsm_check_mode(inst, "updateDiscreteStates", MODE_EVENT) != LSM_OK) return LSM_ERROR;
    return lsm_evaluate(inst, "updateDiscreteStates");
}

lsm_status lsm_enter_continuous_time_mode(lsm_instance *inst) {
    if (lsm_check_mode(inst, "enterContinuousTimeMode", MODE_EVENT) != LSM_OK) return LSM_ERROR;
    inst->mode = MODE_CONTINUOUS;
    return LSM_OK;
}

lsm_status lsm_terminate(lsm_instance *inst) {
    if (lsm_check_mode(inst, "terminate", MODE_EVENT | MODE_CONTINUOUS | MODE_STEP | MODE_INITIALIZATION) != LSM_OK) {
        return LSM_ERROR;
    }
    inst->mode = MODE_TERMINATED;
    return LSM_OK;
}

lsm_status lsm_reset(lsm_instance *inst) {
    if (inst == NULL) return LSM_ERROR;
    lsm_start_values(inst);
    inst->mode = MODE_INSTANTIATED;
    return LSM_OK;
}

static int lsm_settable(const lsm_instance *inst, unsigned long vr, const char **why) {
    int mode = inst->mode;
    if (vr == LSM_VR_TIME) {
        *why = "time is the independent variable: set it with setTime, or through doStep";
        return 0;
    }
    if (vr >= LSM_VR_P && vr < LSM_VR_P + LSM_NP) {
        *why = "a parameter can be set before initialisation, in event mode or between steps";
        return (mode & (MODE_INSTANTIATED | MODE_INITIALIZATION | MODE_EVENT | MODE_STEP)) != 0;
    }
    if (vr >= LSM_VR_U && vr < LSM_VR_U + LSM_NU) {
        *why = "an input cannot be set after terminate";
        return (mode & (MODE_INSTANTIATED | MODE_INITIALIZATION | MODE_EVENT | MODE_CONTINUOUS | MODE_STEP)) != 0;
    }
    if (vr >= LSM_VR_X && vr < LSM_VR_X + LSM_NX) {
        *why = "a state's start value can be set only before initialisation ends (then use setContinuousStates)";
        return (mode & (MODE_INSTANTIATED | MODE_INITIALIZATION)) != 0;
    }
    *why = "outputs, derivatives and event indicators are calculated and cannot be set";
    return 0;
}

lsm_status lsm_set_float64(lsm_instance *inst, const char *function, unsigned long vr, double value) {
    const char *why = "";
    char message[200];
    double previous;
    if (inst == NULL) return LSM_ERROR;
    if (vr >= LSM_NVR) {
        snprintf(message, sizeof message, "unknown value reference %lu (the model has 0..%lu)", vr, (unsigned long)LSM_NVR - 1);
        return lsm_fail(inst, function, message);
    }
    if (!lsm_settable(inst, vr, &why)) {
        snprintf(message, sizeof message, "value reference %lu cannot be set now: %s", vr, why);
        return lsm_fail(inst, function, message);
    }
    if (!isfinite(value)) {
        snprintf(message, sizeof message, "value reference %lu: value must be finite", vr);
        return lsm_fail(inst, function, message);
    }
    previous = inst->data.values[vr];
    inst->data.values[vr] = value;
    inst->dirty = 1;
    /* a parameter changed after initialisation must still satisfy the asserts; if it does
     * not, the FMU keeps the value it had */
    if (vr >= LSM_VR_P && vr < LSM_VR_P + LSM_NP && (inst->mode & (MODE_EVENT | MODE_STEP)) &&
        lsm_check_parameters(inst, function) != LSM_OK) {
        inst->data.values[vr] = previous;
        return LSM_ERROR;
    }
    return LSM_OK;
}

lsm_status lsm_get_float64(lsm_instance *inst, const char *function, unsigned long vr, double *value) {
    char message[160];
    if (inst == NULL) return LSM_ERROR;
    if (vr >= LSM_NVR) {
        snprintf(message, sizeof message, "unknown value reference %lu (the model has 0..%lu)", vr, (unsigned long)LSM_NVR - 1);
        return lsm_fail(inst, function, message);
    }
    if (vr >= LSM_VR_Y && lsm_evaluate(inst, function) != LSM_OK) return LSM_ERROR;
    *value = inst->data.values[vr];
    return LSM_OK;
}

lsm_status lsm_no_variables_of_type(lsm_instance *inst, const char *function, size_t n) {
    if (inst == NULL) return LSM_ERROR;
    if (n == 0) return LSM_OK;
    return lsm_fail(inst, function, "the model has no variables of this type: every value reference is unknown");
}

static lsm_status lsm_check_count(lsm_instance *inst, const char *function, size_t n, size_t expected, const void *array) {
    char message[160];
    if (n != expected) {
        snprintf(message, sizeof message, "%lu values passed, the model has %lu", (unsigned long)n, (unsigned long)expected);
        return lsm_fail(inst, function, message);
    }
    if (n > 0 && array == NULL) return lsm_fail(inst, function, "NULL array");
    return LSM_OK;
}

lsm_status lsm_set_time(lsm_instance *inst, double time) {
    if (lsm_check_mode(inst, "setTime", MODE_EVENT | MODE_CONTINUOUS) != LSM_OK) return LSM_ERROR;
    if (!isfinite(time)) return lsm_fail(inst, "setTime", "time must be finite");
    inst->data.values[LSM_VR_TIME] = time;
    return LSM_OK;
}

lsm_status lsm_set_states(lsm_instance *inst, const double *x, size_t n) {
    size_t i;
    if (lsm_check_mode(inst, "setContinuousStates", MODE_CONTINUOUS | MODE_EVENT) != LSM_OK) return LSM_ERROR;
    if (lsm_check_count(inst, "setContinuousStates", n, LSM_NX, x) != LSM_OK) return LSM_ERROR;
    for (i = 0; i < n; i++) {
        if (!isfinite(x[i])) return lsm_fail(inst, "setContinuousStates", "states must be finite");
    }
    for (i = 0; i < n; i++) inst->data.values[LSM_VR_X + i] = x[i];
    inst->dirty = 1;
    return LSM_OK;
}

static lsm_status lsm_copy_out(lsm_instance *inst, const char *function, double *out, size_t n, size_t expected,
                               size_t offset, int evaluate) {
    if (inst == NULL) return LSM_ERROR;
    if (inst->mode & (MODE_ERROR | MODE_TERMINATED)) return lsm_check_mode(inst, function, 0);
    if (lsm_check_count(inst, function, n, expected, out) != LSM_OK) return LSM_ERROR;
    if (evaluate && lsm_evaluate(inst, function) != LSM_OK) return LSM_ERROR;
    if (n > 0) memcpy(out, inst->data.values + offset, n * sizeof(double));
    return LSM_OK;
}

lsm_status lsm_get_states(lsm_instance *inst, double *x, size_t n) {
    return lsm_copy_out(inst, "getContinuousStates", x, n, LSM_NX, LSM_VR_X, 0);
}

lsm_status lsm_get_derivatives(lsm_instance *inst, double *dx, size_t n) {
    return lsm_copy_out(inst, "getDerivatives", dx, n, LSM_NX, LSM_VR_DX, 1);
}

lsm_status lsm_get_event_indicators(lsm_instance *inst, double *z, size_t n) {
    return lsm_copy_out(inst, "getEventIndicators", z, n, LSM_NZ, LSM_VR_Z, 1);
}

lsm_status lsm_get_nominals(lsm_instance *inst, double *nominals, size_t n) {
    size_t i;
    if (inst == NULL) return LSM_ERROR;
    if (lsm_check_count(inst, "getNominalsOfContinuousStates", n, LSM_NX, nominals) != LSM_OK) return LSM_ERROR;
    for (i = 0; i < n; i++) nominals[i] = 1.0;
    return LSM_OK;
}

lsm_status lsm_completed_integrator_step(lsm_instance *inst) {
    return lsm_check_mode(inst, "completedIntegratorStep", MODE_CONTINUOUS);
}

double lsm_time(const lsm_instance *inst) { return inst->data.values[LSM_VR_TIME]; }

/* ---- Co-Simulation: Dormand-Prince 5(4) with error control and zero-crossing location ---- */

static const double DP_C[7] = {0.0, 1.0 / 5, 3.0 / 10, 4.0 / 5, 8.0 / 9, 1.0, 1.0};
static const double DP_A[7][6] = {
    {0, 0, 0, 0, 0, 0},
    {1.0 / 5, 0, 0, 0, 0, 0},
    {3.0 / 40, 9.0 / 40, 0, 0, 0, 0},
    {44.0 / 45, -56.0 / 15, 32.0 / 9, 0, 0, 0},
    {19372.0 / 6561, -25360.0 / 2187, 64448.0 / 6561, -212.0 / 729, 0, 0},
    {9017.0 / 3168, -355.0 / 33, 46732.0 / 5247, 49.0 / 176, -5103.0 / 18656, 0},
    {35.0 / 384, 0, 500.0 / 1113, 125.0 / 192, -2187.0 / 6784, 11.0 / 84},
};
/* fifth-order weights minus the embedded fourth-order ones */
static const double DP_E[7] = {71.0 / 57600, 0, -71.0 / 16695, 71.0 / 1920, -17253.0 / 339200, 22.0 / 525, -1.0 / 40};

/* One step of size h from x0 (stage k[0] = f(x0) already filled). Writes the fifth-order
 * solution to x1 and returns the scaled RMS error estimate, or -1 if the model fails. */
static double dp_step(lsm_instance *inst, const double *x0, double h, double *x1) {
    int s, j;
    size_t i;
    double sum = 0.0;
    for (s = 1; s < 7; s++) {
        for (i = 0; i < LSM_NX; i++) {
            double acc = x0[i];
            for (j = 0; j < s; j++) acc += h * DP_A[s][j] * inst->k[j][i];
            x1[i] = acc;
        }
        if (lsm_eval_at(inst, x1, inst->k[s], inst->y_scratch, NULL) != 0) return -1.0;
    }
    /* stage 7 is evaluated at the fifth-order solution itself (FSAL), which x1 now holds */
    for (i = 0; i < LSM_NX; i++) {
        double err = 0.0, scale;
        for (j = 0; j < 7; j++) err += h * DP_E[j] * inst->k[j][i];
        scale = inst->data.rtol * (1.0 + fmax(fabs(x0[i]), fabs(x1[i])));
        sum += (err / scale) * (err / scale);
    }
    return LSM_NX > 0 ? sqrt(sum / (double)LSM_NX) : 0.0;
}

static int lsm_any_crossing(const double *z_before, const double *z_after) {
    size_t i;
    for (i = 0; i < LSM_NZ; i++) {
        if ((z_before[i] < 0.0) != (z_after[i] < 0.0)) return 1;
    }
    return 0;
}

static int lsm_indicators_at(lsm_instance *inst, const double *x, double *z) {
    return lsm_eval_at(inst, x, inst->k[6], inst->y_scratch, z);
}

lsm_status lsm_do_step(lsm_instance *inst, double t, double h, double *reached) {
    double *x = inst->data.values + LSM_VR_X;
    double t_now, t_end, step, tol_time;
    int events = 0;
    lsm_status status = LSM_OK;
    if (lsm_check_mode(inst, "doStep", MODE_STEP) != LSM_OK) return LSM_ERROR;
    t_now = inst->data.values[LSM_VR_TIME];
    if (reached) *reached = t_now;
    if (!isfinite(t) || !isfinite(h) || h < 0.0) return lsm_fail(inst, "doStep", "communication step must be finite and >= 0");
    if (fabs(t - t_now) > 1e-9 * (1.0 + fabs(t_now))) {
        char message[160];
        snprintf(message, sizeof message, "current communication point %.17g is not the FMU's time %.17g", t, t_now);
        return lsm_fail(inst, "doStep", message);
    }
    t_now = t;
    t_end = t + h;
    tol_time = 1e-12 * (1.0 + fabs(t_end));
    step = inst->data.step_guess;
    if (lsm_indicators_at(inst, x, inst->z_start) != 0) return lsm_fail(inst, "doStep", "model evaluation failed");
    while (t_end - t_now > tol_time) {
        double err, factor;
        size_t i;
        int last = 0;
        if (step >= t_end - t_now) {
            step = t_end - t_now;
            last = 1;
        }
        if (lsm_eval_at(inst, x, inst->k[0], inst->y_scratch, NULL) != 0) return lsm_fail(inst, "doStep", "model evaluation failed");
        err = dp_step(inst, x, step, inst->x_trial);
        if (err < 0.0 || !isfinite(err)) return lsm_fail(inst, "doStep", "model evaluation failed");
        factor = err > 0.0 ? 0.9 * pow(err, -0.2) : 5.0;
        factor = fmin(5.0, fmax(0.2, factor));
        if (err > 1.0) {
            step *= factor;
            if (step < 1e-14 * (1.0 + fabs(t_now))) return lsm_fail(inst, "doStep", "step size too small");
            continue;
        }
        if (lsm_indicators_at(inst, inst->x_trial, inst->z_trial) != 0) return lsm_fail(inst, "doStep", "model evaluation failed");
        if (LSM_NZ > 0 && lsm_any_crossing(inst->z_start, inst->z_trial) && events < LSM_MAX_EVENTS_PER_STEP) {
            /* Bisect for the first switch; the step restarts just past it, on its new side, so
             * no Runge-Kutta step ever spans a discontinuity of the right-hand side. */
            double lo = 0.0, hi = 1.0;
            memcpy(inst->x_event, inst->x_trial, sizeof inst->x_event);
            while ((hi - lo) * step > tol_time) {
                double mid = 0.5 * (lo + hi);
                /* k[0] = f(x) is still valid: dp_step writes only the later stages */
                if (dp_step(inst, x, mid * step, inst->x_trial) < 0.0 ||
                    lsm_indicators_at(inst, inst->x_trial, inst->z_trial) != 0) {
                    return lsm_fail(inst, "doStep", "model evaluation failed");
                }
                if (lsm_any_crossing(inst->z_start, inst->z_trial)) {
                    hi = mid;
                    memcpy(inst->x_event, inst->x_trial, sizeof inst->x_event);
                } else {
                    lo = mid;
                }
            }
            for (i = 0; i < LSM_NX; i++) x[i] = inst->x_event[i];
            t_now += hi * step;
            events++;
            if (events == LSM_MAX_EVENTS_PER_STEP) {
                lsm_log(inst, LSM_WARNING, "logStatusWarning",
                        "doStep: %d zero crossings in one step at t=%g: no longer locating them", events, t_now);
                status = LSM_WARNING;
            }
            if (lsm_indicators_at(inst, x, inst->z_start) != 0) return lsm_fail(inst, "doStep", "model evaluation failed");
            continue;
        }
        for (i = 0; i < LSM_NX; i++) x[i] = inst->x_trial[i];
        memcpy(inst->z_start, inst->z_trial, sizeof inst->z_start);
        t_now = last ? t_end : t_now + step;
        /* keep the error-controlled size for the next step, not one cut short by t_end */
        if (!last || factor < 1.0) inst->data.step_guess = step * factor;
        step *= factor;
    }
    inst->data.values[LSM_VR_TIME] = t_end;
    inst->dirty = 1;
    if (reached) *reached = t_end;
    if (lsm_evaluate(inst, "doStep") != LSM_OK) return LSM_ERROR;
    return status;
}

/* ---- FMU state ---- */

lsm_status lsm_get_state(lsm_instance *inst, void **state) {
    lsm_data *copy;
    if (inst == NULL) return LSM_ERROR;
    if (state == NULL) return lsm_fail(inst, "getFMUState", "NULL state pointer");
    copy = (lsm_data *)(*state != NULL ? *state : malloc(sizeof(lsm_data)));
    if (copy == NULL) return lsm_fail(inst, "getFMUState", "out of memory");
    *copy = inst->data;
    *state = copy;
    return LSM_OK;
}

lsm_status lsm_set_state(lsm_instance *inst, const void *state) {
    if (inst == NULL) return LSM_ERROR;
    if (state == NULL) return lsm_fail(inst, "setFMUState", "NULL state");
    inst->data = *(const lsm_data *)state;
    inst->dirty = 1;
    return LSM_OK;
}

lsm_status lsm_free_state(lsm_instance *inst, void **state) {
    if (inst == NULL) return LSM_ERROR;
    if (state != NULL) {
        free(*state);
        *state = NULL;
    }
    return LSM_OK;
}

size_t lsm_serialized_size(void) { return sizeof(unsigned long) + sizeof(lsm_data); }

lsm_status lsm_serialize(lsm_instance *inst, const void *state, unsigned char *bytes, size_t size) {
    unsigned long magic = LSM_STATE_MAGIC;
    if (inst == NULL) return LSM_ERROR;
    if (state == NULL || bytes == NULL) return lsm_fail(inst, "serializeFMUState", "NULL argument");
    if (size != lsm_serialized_size()) return lsm_fail(inst, "serializeFMUState", "wrong buffer size");
    memcpy(bytes, &magic, sizeof magic);
    memcpy(bytes + sizeof magic, state, sizeof(lsm_data));
    return LSM_OK;
}

lsm_status lsm_deserialize(lsm_instance *inst, const unsigned char *bytes, size_t size, void **state) {
    unsigned long magic = 0;
    if (inst == NULL) return LSM_ERROR;
    if (bytes == NULL || state == NULL) return lsm_fail(inst, "deserializeFMUState", "NULL argument");
    if (size != lsm_serialized_size()) return lsm_fail(inst, "deserializeFMUState", "not a state of this FMU (size)");
    memcpy(&magic, bytes, sizeof magic);
    if (magic != LSM_STATE_MAGIC) return lsm_fail(inst, "deserializeFMUState", "not a state of this FMU");
    if (*state == NULL) *state = malloc(sizeof(lsm_data));
    if (*state == NULL) return lsm_fail(inst, "deserializeFMUState", "out of memory");
    memcpy(*state, bytes + sizeof magic, sizeof(lsm_data));
    return LSM_OK;
}
