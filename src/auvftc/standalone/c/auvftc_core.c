/* The one definition of auvftc_fail (auvftc_core.h), linked by the FMI layer, the unit
 * cores' test libraries and the TOML fuzz driver alike. */
#include <stdarg.h>
#include <stdio.h>

#include "auvftc_core.h"

int auvftc_fail(auvftc_err *err, const char *fmt, ...)
{
    if (err != NULL) {
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(err->text, sizeof err->text, fmt, ap);
        va_end(ap);
    }
    return -1;
}
