/* lapsim FMU runtime: one model instance, independent of the FMI version.
 *
 * The FMI 2.0 and 3.0 entry points (lapsim_fmi2.c, lapsim_fmi3.c) are thin adapters over
 * this interface: they translate types, statuses and callbacks, and nothing else. The
 * model itself is generated C (CasADi code generation of der(x), the outputs and the event
 * indicators) described by lapsim_model.h.
 *
 * ISO C99, no dependency but libm.
 */
#ifndef LAPSIM_CORE_H
#define LAPSIM_CORE_H

#include <stddef.h>

typedef enum { LSM_OK = 0, LSM_WARNING = 1, LSM_DISCARD = 2, LSM_ERROR = 3, LSM_FATAL = 4 } lsm_status;
typedef enum { LSM_MODEL_EXCHANGE = 0, LSM_CO_SIMULATION = 1 } lsm_interface;

/* Message sink of the adapter: status is an lsm_status, category a log category name. */
typedef void (*lsm_log_function)(void *environment, const char *instance_name, int status,
                                 const char *category, const char *message);

typedef struct lsm_instance lsm_instance;

/* Model facts the adapters report to the importer. */
size_t lsm_number_of_states(void);
size_t lsm_number_of_event_indicators(void);
const char *lsm_instantiation_token(void);

/* NULL (after logging why) when the token does not match or memory is short. */
lsm_instance *lsm_instantiate(const char *instance_name, const char *token, lsm_interface kind,
                              lsm_log_function log, void *environment, int logging_on);
void lsm_free(lsm_instance *instance);
/* The environment given to lsm_instantiate (the adapter's own logging record). */
void *lsm_environment(const lsm_instance *instance);
void lsm_set_logging(lsm_instance *instance, int logging_on);
void lsm_log_error(lsm_instance *instance, const char *function, const char *message);

/* Life cycle. tolerance <= 0 keeps the default relative tolerance of the embedded solver. */
lsm_status lsm_setup(lsm_instance *instance, double tolerance, double start_time);
lsm_status lsm_enter_initialization(lsm_instance *instance);
lsm_status lsm_exit_initialization(lsm_instance *instance);
lsm_status lsm_enter_event_mode(lsm_instance *instance);
lsm_status lsm_update_discrete_states(lsm_instance *instance);
lsm_status lsm_enter_continuous_time_mode(lsm_instance *instance);
lsm_status lsm_terminate(lsm_instance *instance);
lsm_status lsm_reset(lsm_instance *instance);

/* Values by value reference. Every reference is checked: an unknown one, or one that may
 * not be set now (time, outputs, derivatives; states outside initialisation), is an error
 * naming the function and the reference. */
lsm_status lsm_get_float64(lsm_instance *instance, const char *function, unsigned long vr, double *value);
lsm_status lsm_set_float64(lsm_instance *instance, const char *function, unsigned long vr, double value);
/* For the types the model has no variables of: OK for an empty request, else an error. */
lsm_status lsm_no_variables_of_type(lsm_instance *instance, const char *function, size_t n);

/* Model Exchange. */
lsm_status lsm_set_time(lsm_instance *instance, double time);
lsm_status lsm_set_states(lsm_instance *instance, const double *x, size_t n);
lsm_status lsm_get_states(lsm_instance *instance, double *x, size_t n);
lsm_status lsm_get_derivatives(lsm_instance *instance, double *dx, size_t n);
lsm_status lsm_get_event_indicators(lsm_instance *instance, double *z, size_t n);
lsm_status lsm_get_nominals(lsm_instance *instance, double *nominals, size_t n);
lsm_status lsm_completed_integrator_step(lsm_instance *instance);

/* Co-Simulation: integrate from t to t + h with the embedded Dormand-Prince 5(4) solver,
 * stopping at every zero crossing of an event indicator. */
lsm_status lsm_do_step(lsm_instance *instance, double t, double h, double *reached);
double lsm_time(const lsm_instance *instance);

/* FMU state: a full copy of the instance's variable data. */
lsm_status lsm_get_state(lsm_instance *instance, void **state);
lsm_status lsm_set_state(lsm_instance *instance, const void *state);
lsm_status lsm_free_state(lsm_instance *instance, void **state);
size_t lsm_serialized_size(void);
lsm_status lsm_serialize(lsm_instance *instance, const void *state, unsigned char *bytes, size_t size);
lsm_status lsm_deserialize(lsm_instance *instance, const unsigned char *bytes, size_t size, void **state);

#endif
