/* A parser for the subset of TOML that auvftc's settings and model files use
 * (docs/interop.md, "Standalone FMUs"): `key = value` with bare, quoted or dotted keys,
 * `[table]` and `[table.sub]` headers, inline tables `{ k = v, ... }` (what
 * auvftc.config.toml_dumps writes for nested settings), comments, and values that are
 * numbers (integers, floats, inf, nan), booleans, single-line strings ("basic" with
 * escapes, 'literal'), or arrays of numbers, possibly nested one level (a matrix as an
 * array of rows), over several lines. Anything else (arrays of tables, multi-line
 * strings, dates, arrays of strings) is refused with a message naming the key and the
 * line, never skipped.
 */
#ifndef AUVFTC_TOML_H
#define AUVFTC_TOML_H

#include "auvftc_core.h"

#define AUVFTC_TOML_KEY_LEN 160

typedef enum { AUVFTC_TOML_NUMBER, AUVFTC_TOML_BOOL, AUVFTC_TOML_STRING,
               AUVFTC_TOML_ARRAY } auvftc_toml_kind;

typedef struct {
    char key[AUVFTC_TOML_KEY_LEN];   /* the full dotted key: "fdi.threshold" */
    auvftc_toml_kind kind;
    int line;                        /* where it was set (1-based) */
    double number;                   /* NUMBER; BOOL as 0 or 1 */
    int is_integer;                  /* NUMBER written as an integer */
    char *string;                    /* STRING (owned) */
    double *values;                  /* ARRAY: the numbers, row by row (owned) */
    int count;                       /* ARRAY: how many numbers */
    int rows;                        /* ARRAY: 0 for a flat array, else rows of count/rows */
} auvftc_toml_entry;

typedef struct {
    auvftc_toml_entry *entries;
    int n, cap;
} auvftc_toml;

/* Parse `text` (NUL-terminated). 0 on success; -1 with a message in err, and `out`
 * empty (nothing to free), otherwise. */
int auvftc_toml_parse(const char *text, auvftc_toml *out, auvftc_err *err);
void auvftc_toml_free(auvftc_toml *doc);
/* the entry of a full dotted key, or NULL */
const auvftc_toml_entry *auvftc_toml_get(const auvftc_toml *doc, const char *key);
/* a whole file; NULL (and a message) if it cannot be read; free() the result */
char *auvftc_read_file(const char *path, auvftc_err *err);

#endif
