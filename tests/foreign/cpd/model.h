/* The contract between the model (model.c) and the FMI layer (fmi2Functions.c). */
#ifndef CPD_MODEL_H
#define CPD_MODEL_H
#include "config.h"

void setStartValues(ModelData *m);
void calculateValues(ModelData *m);
const char *variableName(unsigned vr);

/* instance states, one bit each, so every API function checks a mask */
typedef enum {
    StartAndEnd = 1 << 0, Instantiated = 1 << 1, InitializationMode = 1 << 2,
    StepComplete = 1 << 3, Terminated = 1 << 4, Error = 1 << 5
} ModelState;
#endif
