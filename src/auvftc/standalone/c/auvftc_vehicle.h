/* Vehicle model files (models/<name>.toml, docs/spec.md §1) for the standalone FMUs: the
 * same layout, defaults and checks as auvftc.model.vehicle.vehicle_from_dict and
 * VehicleParams. */
#ifndef AUVFTC_VEHICLE_H
#define AUVFTC_VEHICLE_H

#include "auvftc_core.h"

/* The file of parameter `model` (a path, or the name of a model bundled in the FMU's
 * resources/models/), parsed and checked into `out`. */
int auvftc_load_vehicle(const char *model, const char *resources, auvftc_vehicle *out,
                        auvftc_err *err);
/* the checks of VehicleParams (structure of M, symmetric positive definite, dissipative
 * D_lin, D_quad >= 0, tau_min < tau_max, r_max, psi_max > 0); `where` names the source */
int auvftc_check_vehicle(const auvftc_vehicle *v, const char *where, auvftc_err *err);

#endif
