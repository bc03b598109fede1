/* ReferencePlayer: the model's own state, captured whole by get/set FMU state.
 * The table itself is constant data (Instance.data), read once from the resources. */
#ifndef REFERENCEPLAYER_CONFIG_H
#define REFERENCEPLAYER_CONFIG_H

typedef struct {
    double ts;     /* sample time: the table's time step (1e-4 s until the table is read) */
} ModelState;

#endif
