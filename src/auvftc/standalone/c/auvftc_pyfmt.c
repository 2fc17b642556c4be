/* Messages in Python's spelling (auvftc_pyfmt.h), shared by the unit cores. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "auvftc_pyfmt.h"

/* repr(float) into out (at least 32 chars) */
const char *auvftc_repr_real(double v, char *out)
{
    char buf[40], digits[24];
    const char *p;
    int prec, nd = 0, e10, i, neg = 0, k = 0;
    if (isnan(v)) return strcpy(out, "nan");
    if (isinf(v)) return strcpy(out, v > 0 ? "inf" : "-inf");
    if (v == 0.0) return strcpy(out, signbit(v) ? "-0.0" : "0.0");
    /* the fewest significant digits that round-trip (printf rounds correctly) */
    for (prec = 1; prec < 17; prec++) {
        snprintf(buf, sizeof buf, "%.*e", prec - 1, v);
        if (strtod(buf, NULL) == v) break;
    }
    if (prec == 17) snprintf(buf, sizeof buf, "%.16e", v);
    p = buf;
    if (*p == '-') { neg = 1; p++; }
    for (; *p && *p != 'e' && *p != 'E'; p++)   /* digits only: any decimal point */
        if (*p >= '0' && *p <= '9' && nd < 20) digits[nd++] = *p;
    e10 = *p ? atoi(p + 1) : 0;
    while (nd > 1 && digits[nd - 1] == '0') nd--;
    if (neg) out[k++] = '-';
    if (e10 >= -4 && e10 < 16) {
        if (e10 < 0) {
            out[k++] = '0';
            out[k++] = '.';
            for (i = 0; i < -e10 - 1; i++) out[k++] = '0';
            for (i = 0; i < nd; i++) out[k++] = digits[i];
        } else {
            for (i = 0; i <= e10; i++) out[k++] = i < nd ? digits[i] : '0';
            out[k++] = '.';
            if (nd <= e10 + 1) out[k++] = '0';
            for (i = e10 + 1; i < nd; i++) out[k++] = digits[i];
        }
        out[k] = '\0';
    } else {
        out[k++] = digits[0];
        if (nd > 1) {
            out[k++] = '.';
            for (i = 1; i < nd; i++) out[k++] = digits[i];
        }
        out[k++] = 'e';
        out[k++] = e10 < 0 ? '-' : '+';
        if (e10 < 0) e10 = -e10;
        if (e10 >= 100) out[k++] = (char)('0' + e10 / 100);
        out[k++] = (char)('0' + e10 / 10 % 10);
        out[k++] = (char)('0' + e10 % 10);
        out[k] = '\0';
    }
    return out;
}

/* a Python list of n floats, "[1.0, nan]", into out (at least 34 n + 2 chars) */
const char *auvftc_repr_list(const double *v, int n, char *out)
{
    char one[40];
    int i;
    strcpy(out, "[");
    for (i = 0; i < n; i++) {
        if (i) strcat(out, ", ");
        strcat(out, auvftc_repr_real(v[i], one));
    }
    return strcat(out, "]");
}

/* repr(str) of Python for the "got ..." of a choice message (at most 200 characters of
 * it: a message stays short), into out (at least 4 * 200 + 8 chars) */
const char *auvftc_repr_str(const char *s, char *out)
{
    char q = '\'';
    size_t i, k = 0;
    if (s == NULL) return strcpy(out, "None");
    if (strchr(s, '\'') != NULL && strchr(s, '"') == NULL) q = '"';
    out[k++] = q;
    for (i = 0; s[i] && i < 200; i++) {
        unsigned char c = (unsigned char)s[i];
        if (c == '\\' || c == (unsigned char)q) {
            out[k++] = '\\';
            out[k++] = (char)c;
        } else if (c == '\n') {
            out[k++] = '\\'; out[k++] = 'n';
        } else if (c == '\r') {
            out[k++] = '\\'; out[k++] = 'r';
        } else if (c == '\t') {
            out[k++] = '\\'; out[k++] = 't';
        } else if (c < 0x20 || c == 0x7f) {
            snprintf(out + k, 5, "\\x%02x", c);
            k += 4;
        } else {
            out[k++] = (char)c;
        }
    }
    if (s[i]) { memcpy(out + k, "...", 3); k += 3; }
    out[k++] = q;
    out[k] = '\0';
    return out;
}

/* The FMU's check_choice (auvftc.fmi.slave): value one of choices (n of them) -> its
 * index in *out, else -1 and "parameter 'name' must be one of a, b; got 'x'". */
int auvftc_check_choice(const char *value, const char *name, const char *const *choices,
                        int n, int *out, auvftc_err *err)
{
    char list[256] = "", got[820];
    int i;
    for (i = 0; i < n; i++)
        if (value != NULL && strcmp(value, choices[i]) == 0) {
            *out = i;
            return 0;
        }
    for (i = 0; i < n; i++) {
        if (i) strcat(list, ", ");
        strcat(list, choices[i]);
    }
    return auvftc_fail(err, "parameter '%s' must be one of %s; got %s", name, list,
                       auvftc_repr_str(value, got));
}

/* auvftc.config.as_float for a float that is already a number: finite (unless
 * allow_inf) and inside lo..hi (open ends on request); key is the FMU variable. */
int auvftc_as_float(double v, const char *key, double lo, double hi, int lo_open,
                    int hi_open, int allow_inf, auvftc_err *err)
{
    char a[40], b[40], c[40];
    if (isnan(v) || (isinf(v) && !allow_inf))
        return auvftc_fail(err, "'%s' must be finite, got %s", key, auvftc_repr_real(v, a));
    if (v < lo || v > hi || (lo_open && v == lo) || (hi_open && v == hi))
        return auvftc_fail(err, "'%s' must be in %c%s, %s%c, got %s", key,
                           lo_open ? '(' : '[', auvftc_repr_real(lo, a), auvftc_repr_real(hi, b),
                           hi_open ? ')' : ']', auvftc_repr_real(v, c));
    return 0;
}

/* Python's max(a, b) for floats: a unless b is larger */
double auvftc_py_max(double a, double b) { return b > a ? b : a; }

double auvftc_py_min(double a, double b) { return b < a ? b : a; }
