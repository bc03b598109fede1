#ifndef PASSTHROUGH_CONFIG_H
#define PASSTHROUGH_CONFIG_H
typedef struct { int unused; } ModelState;
#endif
