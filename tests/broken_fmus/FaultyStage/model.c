/* FaultyStage: x(k+1) = x(k) + 0.2 (x_r - x(k)), and a fault after 5 ms. For tests only. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "instance.h"

static int runs = 0;   /* shared by all instances: what makes fault 6 non-repeatable */
static int closed_stdout = 0;

double model_sample_time(const Instance *inst) { return inst->s.values[VR_Ts]; }
void model_start(Instance *inst) { memset(&inst->s.model, 0, sizeof(ModelState)); }
const char *model_prepare(Instance *inst) { (void)inst; return NULL; }

const char *model_initialize(Instance *inst) {
    runs++;
    inst->s.model.x = 0;
    V(inst, x) = 0;
    return NULL;
}

const char *model_sample(Instance *inst) {
    double t = current_time(inst);
    int fault = (int)V(inst, fault);
    double gain = (fault == 5) ? 2.01 : 0.2;         /* 2.01: |1 - gain| > 1, the loop diverges */
    inst->s.model.x += gain * (V(inst, x_r) - inst->s.model.x);
    V(inst, x) = inst->s.model.x + (fault == 6 ? 0.01 * runs : 0.0);
    if (t > 0.005 && runs > (int)V(inst, fault_after_runs)) {
        if (fault == 1) V(inst, x) = NAN;
        if (fault == 2) { volatile int *p = NULL; *p = 1; }
        if (fault == 3) { for (;;) { } }
        if (fault == 4) exit(3);
        if (fault == 7 && !malloc(1 << 20)) abort();   /* allocates 1 MiB a step, never freed */
        if (fault == 8 && !closed_stdout) {              /* a log line that is not UTF-8, and stdout closed */
            logf_(inst, RS_WARNING, "closing stdout \xff\xfe now");
            close(1);
            closed_stdout = 1;
        }
        if (fault == 9)                                  /* a log line of 500 characters every step */
            logf_(inst, RS_WARNING, "%0500d", 9);
    }
    return NULL;
}
