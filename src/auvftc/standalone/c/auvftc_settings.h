/* The settings of an observer or controller FMU, in C (auvftc.fmi.binder.SettingsBinder):
 * the String parameter `settings` (TOML text of the settings table, optionally naming a
 * `preset`), then every parameter the host set explicitly, over the unit's defaults.
 * A unit describes its settings struct through an auvftc_settings_api (its field table
 * and setters); this file does the rest once for every unit. */
#ifndef AUVFTC_SETTINGS_H
#define AUVFTC_SETTINGS_H

#include <stddef.h>

#include "auvftc_core.h"
#include "auvftc_fmi2.h"

enum { AUVFTC_SET_REAL = 0, AUVFTC_SET_INT = 1, AUVFTC_SET_BOOL = 2, AUVFTC_SET_CHOICE = 3 };

typedef struct {
    const char *key;        /* settings key as in Python / TOML ("fdi.threshold") */
    int type;               /* AUVFTC_SET_* */
    int count;              /* values (a matrix: rows * rows) */
    int rows;               /* a matrix's order, else 0 */
    int fmu_parameter;      /* 1: the FMU has parameter `key` (a vector or matrix:
                               `key[i]`, the diagonal of a matrix) */
} auvftc_setting_info;

typedef struct {
    size_t n_fields;
    void (*field)(size_t i, auvftc_setting_info *out);
    /* the setters of the unit's config (shape checks only; validation is the core's) */
    int (*set_real)(void *cfg, const char *key, const double *v, int count, auvftc_err *err);
    int (*set_diag)(void *cfg, const char *key, int i, double v, auvftc_err *err);
    int (*set_int)(void *cfg, const char *key, int v, auvftc_err *err);
    int (*set_choice)(void *cfg, const char *key, const char *v, auvftc_err *err);
    /* the named preset over the defaults (cfg is the defaults when called) */
    int (*preset)(void *cfg, const char *name, auvftc_err *err);
    /* a nested table ("fdi") the text gives starts from that table's defaults, as a
     * nested settings table of Python's from_dict does; NULL: no nested tables */
    void (*reset_table)(void *cfg, const char *table);
} auvftc_settings_api;

/* The four setters of an auvftc_settings_api over a unit's own typed setters
 * (PREFIX_config_set_real, ..._set_diag, ..._set_int, ..._set_choice of CFG_TYPE):
 * defines static functions PREFIX_api_set_real, ... for the API struct. */
#define AUVFTC_SETTINGS_SETTERS(PREFIX, CFG_TYPE)                                         \
    static int PREFIX##_api_set_real(void *cfg, const char *key, const double *v, int n,  \
                                     auvftc_err *err)                                     \
    {                                                                                     \
        return PREFIX##_config_set_real((CFG_TYPE *)cfg, key, v, n, err);                 \
    }                                                                                     \
    static int PREFIX##_api_set_diag(void *cfg, const char *key, int i, double v,         \
                                     auvftc_err *err)                                     \
    {                                                                                     \
        return PREFIX##_config_set_diag((CFG_TYPE *)cfg, key, i, v, err);                 \
    }                                                                                     \
    static int PREFIX##_api_set_int(void *cfg, const char *key, int v, auvftc_err *err)   \
    {                                                                                     \
        return PREFIX##_config_set_int((CFG_TYPE *)cfg, key, v, err);                     \
    }                                                                                     \
    static int PREFIX##_api_set_choice(void *cfg, const char *key, const char *v,         \
                                       auvftc_err *err)                                   \
    {                                                                                     \
        return PREFIX##_config_set_choice((CFG_TYPE *)cfg, key, v, err);                  \
    }                                                                                     \
    static int PREFIX##_api_preset(void *cfg, const char *name, auvftc_err *err)          \
    {                                                                                     \
        return PREFIX##_config_preset((CFG_TYPE *)cfg, name, err);                        \
    }

/* cfg (holding the defaults) <- the `settings` text <- the explicitly set parameters.
 * A key the text cannot give, or a value of the wrong kind, is refused with a message
 * that names it ("'fdi.threshold' (in parameter 'settings') ..."), never ignored. */
int auvftc_apply_settings(void *cfg, const auvftc_settings_api *api, const auvftc_store *s,
                          auvftc_err *err);

#endif
