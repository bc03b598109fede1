/* FaultyLearner: a learner FMU with the ReferenceLearner's interface that plays x_r = 0 and, once `fault_after`
 * repetitions are done, fails as `fault` says. For tests only: what the master does with a learner FMU that is
 * someone else's code. */
#include <stdlib.h>
#include <string.h>
#include "instance.h"

double model_sample_time(const Instance *inst) { return inst->s.values[VR_Ts]; }
void model_start(Instance *inst) { memset(&inst->s.model, 0, sizeof(ModelState)); }
const char *model_prepare(Instance *inst) { (void)inst; return NULL; }

const char *model_initialize(Instance *inst) {
    if (V(inst, period) < 1) return "period must be set (the samples of a repetition)";
    inst->s.model.k = 0;
    return NULL;
}

const char *model_sample(Instance *inst) {
    long long n = (long long)V(inst, period);
    V(inst, x_r) = 0.0;
    V(inst, repetition) = (double)(++inst->s.model.k / n);
    if (V(inst, repetition) < V(inst, fault_after)) return NULL;
    switch ((int)V(inst, fault)) {
        case 1: return "the learner's update failed";            /* doStep returns fmi2Error */
        case 2: { volatile int *p = NULL; *p = 1; break; }       /* segfault */
        case 3: for (;;) { }                                     /* hang */
        case 4: exit(3);                                         /* exit(), with the master's own "stopped" code */
        default: break;
    }
    return NULL;
}
