/* Messages in Python's spelling, shared by the unit cores (plant, fault blocks): the
 * standalone FMUs' messages are those of the Python FMUs, whose numbers are Python's
 * repr of a float (the shortest digits that read back to the value, fixed notation for
 * decimal exponents -4 <= e < 16, else d.ddde+XX) and whose checks are
 * auvftc.config.as_float / auvftc.fmi.slave.check_choice. */
#ifndef AUVFTC_PYFMT_H
#define AUVFTC_PYFMT_H

#include "auvftc_core.h"

const char *auvftc_repr_real(double v, char *out);
const char *auvftc_repr_list(const double *v, int n, char *out);
const char *auvftc_repr_str(const char *s, char *out);
int auvftc_check_choice(const char *value, const char *name, const char *const *choices,
                        int n, int *out, auvftc_err *err);
int auvftc_as_float(double v, const char *key, double lo, double hi, int lo_open,
                    int hi_open, int allow_inf, auvftc_err *err);
double auvftc_py_max(double a, double b);
double auvftc_py_min(double a, double b);

#endif
