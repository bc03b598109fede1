/* PiezoStage: the model's own state, captured whole by get/set FMU state: one axis of
 * fmus/common/piezo_axis.h (the physics and the servo, shared with fmus/XYStage). */
#ifndef PIEZOSTAGE_CONFIG_H
#define PIEZOSTAGE_CONFIG_H
#include "piezo_axis.h"

typedef PiezoAxis ModelState;

#endif
