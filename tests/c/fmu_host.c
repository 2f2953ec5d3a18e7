/* A minimal FMI host for the hardening test: loads one lapsim FMU binary with dlopen
 * (the host itself is linked without libm) and calls it with bad value references.
 * Usage: fmu_host BINARY FMI_VERSION(2|3) TOKEN N_VALUE_REFERENCES OUTPUT_VR
 * Prints one line per check; exit status 0 only if every check holds. A crash of the
 * binary is a crash of this process, which the test sees as a negative return code. */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

static int failures = 0;

static void check(int ok, const char *what) {
    printf("%s %s\n", ok ? "ok" : "FAIL", what);
    if (!ok) failures++;
}

static void *symbol(void *library, const char *name) {
    void *address = dlsym(library, name);
    if (address == NULL) {
        printf("FAIL missing symbol %s\n", name);
        exit(3);
    }
    return address;
}

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category, fmi2String message, ...) {
    (void)env;
    (void)name;
    (void)status;
    (void)category;
    (void)message;
}

static const unsigned int bad_references[] = {0u, 0u, 100000000u, 4294967295u};

static int run_fmi2(void *lib, const char *token, unsigned int n_vr, unsigned int output_vr) {
    fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *)symbol(lib, "fmi2Instantiate");
    fmi2GetRealTYPE *get_real = (fmi2GetRealTYPE *)symbol(lib, "fmi2GetReal");
    fmi2SetRealTYPE *set_real = (fmi2SetRealTYPE *)symbol(lib, "fmi2SetReal");
    fmi2GetIntegerTYPE *get_integer = (fmi2GetIntegerTYPE *)symbol(lib, "fmi2GetInteger");
    fmi2SetupExperimentTYPE *setup = (fmi2SetupExperimentTYPE *)symbol(lib, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter_init = (fmi2EnterInitializationModeTYPE *)symbol(lib, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *exit_init = (fmi2ExitInitializationModeTYPE *)symbol(lib, "fmi2ExitInitializationMode");
    fmi2DoStepTYPE *do_step = (fmi2DoStepTYPE *)symbol(lib, "fmi2DoStep");
    fmi2FreeInstanceTYPE *free_instance = (fmi2FreeInstanceTYPE *)symbol(lib, "fmi2FreeInstance");
    fmi2CallbackFunctions callbacks = {logger2, calloc, free, NULL, NULL};
    fmi2CallbackFunctions silent = {NULL, calloc, free, NULL, NULL};
    unsigned int bad[4];
    double value = 0.0;
    int k, interface;
    memcpy(bad, bad_references, sizeof bad);
    bad[0] = n_vr;
    bad[1] = n_vr + 1;
    check(instantiate("x", fmi2CoSimulation, "{wrong-token}", "", &callbacks, fmi2False, fmi2False) == NULL,
          "fmi2Instantiate refuses a wrong GUID");
    for (interface = 0; interface < 2; interface++) {
        fmi2Component c = instantiate("host", interface ? fmi2CoSimulation : fmi2ModelExchange, token, "",
                                      interface ? &silent : &callbacks, fmi2False, fmi2False);
        check(c != NULL, "fmi2Instantiate");
        if (c == NULL) return 1;
        for (k = 0; k < 4; k++) {
            check(get_real(c, &bad[k], 1, &value) == fmi2Error, "fmi2GetReal of a bad value reference is an error");
            check(set_real(c, &bad[k], 1, &value) == fmi2Error, "fmi2SetReal of a bad value reference is an error");
        }
        check(get_integer(c, &bad[0], 1, (fmi2Integer *)&k) == fmi2Error, "fmi2GetInteger of any reference is an error");
        check(setup(c, fmi2False, 0.0, 2.5, fmi2False, 0.0) == fmi2OK, "fmi2SetupExperiment");
        check(enter_init(c) == fmi2OK && exit_init(c) == fmi2OK, "initialisation");
        bad[2] = 0u; /* time */
        check(get_real(c, &bad[2], 1, &value) == fmi2OK && value == 2.5, "time (value reference 0) reads the start time");
        check(set_real(c, &bad[2], 1, &value) == fmi2Error, "time cannot be set");
        check(set_real(c, &output_vr, 1, &value) == fmi2Error, "an output cannot be set");
        if (interface) {
            check(do_step(c, 2.5, 0.01, fmi2True) == fmi2OK, "fmi2DoStep");
            check(do_step(c, 7.0, 0.01, fmi2True) == fmi2Error, "fmi2DoStep from a wrong time is an error");
        }
        bad[2] = 100000000u;
        free_instance(c);
    }
    return failures;
}

static int run_fmi3(void *lib, const char *token, unsigned int n_vr, unsigned int output_vr) {
    fmi3InstantiateModelExchangeTYPE *instantiate_me = (fmi3InstantiateModelExchangeTYPE *)symbol(lib, "fmi3InstantiateModelExchange");
    fmi3InstantiateCoSimulationTYPE *instantiate_cs = (fmi3InstantiateCoSimulationTYPE *)symbol(lib, "fmi3InstantiateCoSimulation");
    fmi3GetFloat64TYPE *get = (fmi3GetFloat64TYPE *)symbol(lib, "fmi3GetFloat64");
    fmi3SetFloat64TYPE *set = (fmi3SetFloat64TYPE *)symbol(lib, "fmi3SetFloat64");
    fmi3GetInt32TYPE *get_int32 = (fmi3GetInt32TYPE *)symbol(lib, "fmi3GetInt32");
    fmi3EnterInitializationModeTYPE *enter_init = (fmi3EnterInitializationModeTYPE *)symbol(lib, "fmi3EnterInitializationMode");
    fmi3ExitInitializationModeTYPE *exit_init = (fmi3ExitInitializationModeTYPE *)symbol(lib, "fmi3ExitInitializationMode");
    fmi3DoStepTYPE *do_step = (fmi3DoStepTYPE *)symbol(lib, "fmi3DoStep");
    fmi3GetFMUStateTYPE *get_state = (fmi3GetFMUStateTYPE *)symbol(lib, "fmi3GetFMUState");
    fmi3SetFMUStateTYPE *set_state = (fmi3SetFMUStateTYPE *)symbol(lib, "fmi3SetFMUState");
    fmi3FreeFMUStateTYPE *free_state = (fmi3FreeFMUStateTYPE *)symbol(lib, "fmi3FreeFMUState");
    fmi3DeserializeFMUStateTYPE *deserialize = (fmi3DeserializeFMUStateTYPE *)symbol(lib, "fmi3DeserializeFMUState");
    fmi3FreeInstanceTYPE *free_instance = (fmi3FreeInstanceTYPE *)symbol(lib, "fmi3FreeInstance");
    unsigned int bad[4];
    double value = 0.0;
    fmi3Int32 integer = 0;
    fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
    fmi3Float64 last = 0.0;
    fmi3FMUState state = NULL;
    unsigned char garbage[16] = {0};
    int k, interface;
    memcpy(bad, bad_references, sizeof bad);
    bad[0] = n_vr;
    bad[1] = n_vr + 1;
    check(instantiate_me("x", "{wrong-token}", "", fmi3False, fmi3False, NULL, NULL) == NULL,
          "fmi3InstantiateModelExchange refuses a wrong token");
    for (interface = 0; interface < 2; interface++) {
        fmi3Instance c = interface ? instantiate_cs("host", token, "", fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL, NULL, NULL)
                                   : instantiate_me("host", token, "", fmi3False, fmi3False, NULL, NULL);
        check(c != NULL, "fmi3Instantiate");
        if (c == NULL) return 1;
        for (k = 0; k < 4; k++) {
            check(get(c, &bad[k], 1, &value, 1) == fmi3Error, "fmi3GetFloat64 of a bad value reference is an error");
            check(set(c, &bad[k], 1, &value, 1) == fmi3Error, "fmi3SetFloat64 of a bad value reference is an error");
        }
        check(get(c, &output_vr, 1, &value, 2) == fmi3Error, "fmi3GetFloat64 with nValues != nValueReferences is an error");
        check(get_int32(c, &bad[0], 1, &integer, 1) == fmi3Error, "fmi3GetInt32 of any reference is an error");
        check(enter_init(c, fmi3False, 0.0, 2.5, fmi3False, 0.0) == fmi3OK && exit_init(c) == fmi3OK, "initialisation");
        bad[2] = 0u; /* time */
        check(get(c, &bad[2], 1, &value, 1) == fmi3OK && value == 2.5, "time (value reference 0) reads the start time");
        check(set(c, &bad[2], 1, &value, 1) == fmi3Error, "time cannot be set");
        check(set(c, &output_vr, 1, &value, 1) == fmi3Error, "an output cannot be set");
        check(deserialize(c, garbage, sizeof garbage, &state) == fmi3Error, "deserialising garbage is an error");
        if (interface) {
            double before, after;
            check(get_state(c, &state) == fmi3OK, "fmi3GetFMUState");
            check(do_step(c, 2.5, 0.5, fmi3True, &event, &terminate, &early, &last) == fmi3OK && last == 3.0, "fmi3DoStep");
            get(c, &output_vr, 1, &before, 1);
            check(set_state(c, state) == fmi3OK, "fmi3SetFMUState");
            check(do_step(c, 2.5, 0.5, fmi3True, &event, &terminate, &early, &last) == fmi3OK, "fmi3DoStep again");
            get(c, &output_vr, 1, &after, 1);
            check(before == after, "a restored state repeats the step exactly");
            check(free_state(c, &state) == fmi3OK && state == NULL, "fmi3FreeFMUState");
        }
        bad[2] = 100000000u;
        free_instance(c);
    }
    return failures;
}

int main(int argc, char **argv) {
    void *lib;
    if (argc != 6) {
        fprintf(stderr, "usage: %s BINARY FMI_VERSION TOKEN N_VALUE_REFERENCES OUTPUT_VR\n", argv[0]);
        return 2;
    }
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        printf("FAIL dlopen: %s\n", dlerror());
        return 4;
    }
    if (strcmp(argv[2], "2") == 0) {
        run_fmi2(lib, argv[3], (unsigned int)strtoul(argv[4], NULL, 10), (unsigned int)strtoul(argv[5], NULL, 10));
    } else {
        run_fmi3(lib, argv[3], (unsigned int)strtoul(argv[4], NULL, 10), (unsigned int)strtoul(argv[5], NULL, 10));
    }
    dlclose(lib);
    return failures ? 1 : 0;
}
