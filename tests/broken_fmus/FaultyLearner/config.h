#ifndef FAULTY_LEARNER_CONFIG_H
#define FAULTY_LEARNER_CONFIG_H
typedef struct { long long k; } ModelState;
#endif
