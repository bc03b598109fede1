/* Passthrough: the output follows the input at every sample. */
#include "instance.h"

double model_sample_time(const Instance *inst) { return inst->s.values[VR_Ts]; }
void model_start(Instance *inst) { (void)inst; }
const char *model_prepare(Instance *inst) { (void)inst; return NULL; }
const char *model_initialize(Instance *inst) { V(inst, x) = V(inst, x_r); return NULL; }
const char *model_sample(Instance *inst) { V(inst, x) = V(inst, x_r); return NULL; }
