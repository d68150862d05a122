/* cablesus -- GENERATED FILE, DO NOT EDIT (make regenerate).
 * Every generated C function: include this header and compile and link the units
 * cablesus_plant.c, cablesus_closed_loop.c, cablesus_mismatch.c, cablesus_slack.c, cablesus_mpc.c, cablesus_thrust.c. */
#include "cablesus_plant.h"
#include "cablesus_closed_loop.h"
#include "cablesus_mismatch.h"
#include "cablesus_slack.h"
#include "cablesus_mpc.h"
#include "cablesus_thrust.h"
