#ifndef FAULTY_CONFIG_H
#define FAULTY_CONFIG_H
typedef struct { double x; } ModelState;
#endif
