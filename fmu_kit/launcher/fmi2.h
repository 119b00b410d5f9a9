/* The FMI 2.0 types and function signatures the launcher forwards (FMI 2.0.4,
 * sections 2.1.2-2.1.4 and 4.2). Written from the standard, so that building the
 * FMU needs no copy of the official headers. */
#ifndef PLANT_FMU_FMI2_H
#define PLANT_FMU_FMI2_H

#include <stddef.h>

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

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String instanceName, fmi2Status,
                                   fmi2String category, fmi2String message, ...);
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

/* X(name, parameter list, argument list) for the functions that take an fmi2Component
 * and return fmi2Status, apart from fmi2SetDebugLogging and fmi2DoStep (which the
 * launcher treats on their own): the launcher forwards these uniformly. */
#define FMI2_STATUS_FUNCTIONS(X)                                                                   \
    X(SetupExperiment, (fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,          \
                        fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime),        \
      (c, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))                       \
    X(EnterInitializationMode, (fmi2Component c), (c))                                              \
    X(ExitInitializationMode, (fmi2Component c), (c))                                               \
    X(Terminate, (fmi2Component c), (c))                                                            \
    X(Reset, (fmi2Component c), (c))                                                                \
    X(GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]),      \
      (c, vr, nvr, value))                                                                          \
    X(GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]),\
      (c, vr, nvr, value))                                                                          \
    X(GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]),\
      (c, vr, nvr, value))                                                                          \
    X(GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]),  \
      (c, vr, nvr, value))                                                                          \
    X(SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,                         \
                const fmi2Real value[]), (c, vr, nvr, value))                                       \
    X(SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,                      \
                   const fmi2Integer value[]), (c, vr, nvr, value))                                 \
    X(SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,                      \
                   const fmi2Boolean value[]), (c, vr, nvr, value))                                 \
    X(SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,                       \
                  const fmi2String value[]), (c, vr, nvr, value))                                   \
    X(GetFMUstate, (fmi2Component c, fmi2FMUstate *state), (c, state))                              \
    X(SetFMUstate, (fmi2Component c, fmi2FMUstate state), (c, state))                               \
    X(FreeFMUstate, (fmi2Component c, fmi2FMUstate *state), (c, state))                             \
    X(SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate state, size_t *size), (c, state, size))\
    X(SerializeFMUstate, (fmi2Component c, fmi2FMUstate state, fmi2Byte serializedState[],          \
                          size_t size), (c, state, serializedState, size))                          \
    X(DeSerializeFMUstate, (fmi2Component c, const fmi2Byte serializedState[], size_t size,         \
                            fmi2FMUstate *state), (c, serializedState, size, state))                \
    X(GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference vUnknown_ref[],          \
                                 size_t nUnknown, const fmi2ValueReference vKnown_ref[],            \
                                 size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]),    \
      (c, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown))                          \
    X(SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,         \
                                const fmi2Integer order[], const fmi2Real value[]),                 \
      (c, vr, nvr, order, value))                                                                   \
    X(GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,        \
                                 const fmi2Integer order[], fmi2Real value[]),                      \
      (c, vr, nvr, order, value))                                                                   \
    X(CancelStep, (fmi2Component c), (c))                                                           \
    X(GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *value), (c, s, value))       \
    X(GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *value), (c, s, value))     \
    X(GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *value), (c, s, value))\
    X(GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value), (c, s, value))\
    X(GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *value), (c, s, value))

typedef fmi2Status fmi2DoStepTYPE(fmi2Component c, fmi2Real currentCommunicationPoint,
                                  fmi2Real communicationStepSize,
                                  fmi2Boolean noSetFMUStatePriorToCurrentPoint);
typedef fmi2Status fmi2SetDebugLoggingTYPE(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                           const fmi2String categories[]);
typedef fmi2Component fmi2InstantiateTYPE(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                          fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                          fmi2Boolean loggingOn);
typedef void fmi2FreeInstanceTYPE(fmi2Component c);
typedef const char *fmi2GetTypesPlatformTYPE(void);
typedef const char *fmi2GetVersionTYPE(void);

#endif
