/* The TOML subset parser of the standalone FMUs (auvftc_toml.h).
 *
 * Written for hostile input (a host may pass any bytes as the `settings` parameter):
 * every read is bounded by the NUL terminator, keys and nesting have fixed limits, and
 * every failure frees what was built and reports the line. tests/test_standalone_fuzz.py
 * (through the driver tests/c/toml_fuzz.c, under ASan and UBSan) checks it against
 * Python's tomllib and fuzzes it with random bytes and mutations.
 */
#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "auvftc_toml.h"

#define MAX_TEXT (1 << 22)     /* 4 MiB: far above any settings table */
#define MAX_ARRAY 1000000
/* keys per document: far above any settings table (the largest has 32), and a bound
 * on add_entry's duplicate check, which compares every new key with all before it */
#define MAX_ENTRIES 4096

typedef struct {
    const char *p;
    int line;
    char table[AUVFTC_TOML_KEY_LEN];
    char (*tables)[AUVFTC_TOML_KEY_LEN];   /* the [table] headers seen so far (owned) */
    int n_tables, cap_tables;
    char (*sealed)[AUVFTC_TOML_KEY_LEN];   /* the inline tables seen so far (owned): TOML
                                              forbids adding keys to one afterwards */
    int n_sealed, cap_sealed;
    int inline_depth;                      /* > 0 while inside an inline table */
    auvftc_toml *doc;
    auvftc_err *err;
} Parser;

static int fail_at(Parser *ps, const char *key, const char *what)
{
    if (key != NULL && key[0] != '\0')
        return auvftc_fail(ps->err, "line %d: '%s': %s", ps->line, key, what);
    return auvftc_fail(ps->err, "line %d: %s", ps->line, what);
}

static void skip_ws(Parser *ps)
{
    while (*ps->p == ' ' || *ps->p == '\t') ps->p++;
}

/* white space, comments and new lines (inside arrays) */
static void skip_ws_nl(Parser *ps)
{
    for (;;) {
        skip_ws(ps);
        if (*ps->p == '#') {
            while (*ps->p != '\0' && *ps->p != '\n') ps->p++;
        } else if (*ps->p == '\r' && ps->p[1] == '\n') {
            ps->p++;
        } else if (*ps->p == '\n') {
            ps->p++;
            ps->line++;
        } else {
            return;
        }
    }
}

/* the rest of the line must be empty or a comment */
static int end_of_line(Parser *ps, const char *key)
{
    skip_ws(ps);
    if (*ps->p == '#')
        while (*ps->p != '\0' && *ps->p != '\n') ps->p++;
    if (*ps->p == '\r' && ps->p[1] == '\n') ps->p++;
    if (*ps->p == '\n') {
        ps->p++;
        ps->line++;
        return 0;
    }
    if (*ps->p == '\0') return 0;
    return fail_at(ps, key, "unexpected text after the value");
}

static int is_bare(char ch)
{
    return isalnum((unsigned char)ch) || ch == '_' || ch == '-';
}

/* a string body after its opening quote; writes at most size - 1 bytes to out (or
 * allocates when out is NULL: *alloc receives it) */
static int parse_string_body(Parser *ps, char quote, char *out, size_t size, char **alloc,
                             const char *key)
{
    size_t cap = out ? size : 64, len = 0;
    char *buf = out ? out : malloc(cap);
    if (buf == NULL) return fail_at(ps, key, "out of memory");
    if (quote == '"' && ps->p[0] == '"' && ps->p[1] == '"') {
        if (!out) free(buf);
        return fail_at(ps, key, "multi-line strings are not supported by the standalone "
                                "FMU's TOML reader");
    }
    if (quote == '\'' && ps->p[0] == '\'' && ps->p[1] == '\'') {
        if (!out) free(buf);
        return fail_at(ps, key, "multi-line strings are not supported by the standalone "
                                "FMU's TOML reader");
    }
    for (;;) {
        char ch = *ps->p;
        if (ch == '\0' || ch == '\n') {
            if (!out) free(buf);
            return fail_at(ps, key, "unterminated string");
        }
        ps->p++;
        if (ch == quote) break;
        if (ch == '\\' && quote == '"') {
            char esc = *ps->p;
            if (esc == '\0') {
                if (!out) free(buf);
                return fail_at(ps, key, "unterminated string");
            }
            ps->p++;
            switch (esc) {
            case 'n': ch = '\n'; break;
            case 't': ch = '\t'; break;
            case 'r': ch = '\r'; break;
            case 'b': ch = '\b'; break;
            case 'f': ch = '\f'; break;
            case '"': ch = '"'; break;
            case '\\': ch = '\\'; break;
            default:
                if (!out) free(buf);
                return fail_at(ps, key, "unsupported escape in a string (only \\n \\t \\r "
                                        "\\b \\f \\\" \\\\)");
            }
        }
        if (len + 1 >= cap) {
            if (out) return fail_at(ps, key, "key too long");
            if (cap >= MAX_TEXT) {
                free(buf);
                return fail_at(ps, key, "string too long");
            }
            char *grown = realloc(buf, cap * 2);
            if (grown == NULL) {
                free(buf);
                return fail_at(ps, key, "out of memory");
            }
            buf = grown;
            cap *= 2;
        }
        buf[len++] = ch;
    }
    buf[len] = '\0';
    if (!out) *alloc = buf;
    return 0;
}

/* one key part (bare or quoted) appended to key */
static int parse_key_part(Parser *ps, char *key, size_t size)
{
    size_t used = strlen(key);
    char part[AUVFTC_TOML_KEY_LEN];
    if (*ps->p == '"' || *ps->p == '\'') {
        char quote = *ps->p++;
        if (parse_string_body(ps, quote, part, sizeof part, NULL, key) != 0) return -1;
    } else {
        size_t n = 0;
        while (is_bare(*ps->p)) {
            if (n + 1 >= sizeof part) return fail_at(ps, key, "key too long");
            part[n++] = *ps->p++;
        }
        part[n] = '\0';
        if (n == 0) return fail_at(ps, key, "a key was expected");
    }
    if (used + strlen(part) + 2 > size) return fail_at(ps, key, "key too long");
    if (used) strcat(key, ".");
    strcat(key, part);
    return 0;
}

static int parse_key(Parser *ps, char *key, size_t size)
{
    for (;;) {
        skip_ws(ps);
        if (parse_key_part(ps, key, size) != 0) return -1;
        skip_ws(ps);
        if (*ps->p != '.') return 0;
        ps->p++;
    }
}

/* the value of digit ch in base 2, 8 or 16, or -1 */
static int hexval_in_base(char ch, int base)
{
    int v = ch >= '0' && ch <= '9' ? ch - '0' : ch >= 'a' && ch <= 'f' ? ch - 'a' + 10 :
            ch >= 'A' && ch <= 'F' ? ch - 'A' + 10 : -1;
    return v < base ? v : -1;
}

/* a TOML number (decimal, 0x/0o/0b integers, floats, inf, nan; '_' between digits) */
static int parse_number(Parser *ps, const char *key, double *value, int *is_integer)
{
    char buf[128];
    size_t n = 0;
    const char *s = ps->p;
    while (*s != '\0' && (isalnum((unsigned char)*s) || *s == '_' || *s == '.' ||
                          *s == '+' || *s == '-')) {
        if (n + 1 >= sizeof buf) return fail_at(ps, key, "number too long");
        if (*s == '_') {
            /* between two digits (hexadecimal ones only in a 0x integer: "1_e5" is not
             * TOML) */
            const int hex = n >= 2 && buf[0] == '0' && buf[1] == 'x';
            if (n == 0 || !(hex ? isxdigit((unsigned char)buf[n - 1])
                                : isdigit((unsigned char)buf[n - 1])) ||
                !(hex ? isxdigit((unsigned char)s[1]) : isdigit((unsigned char)s[1])))
                return fail_at(ps, key, "misplaced '_' in a number");
            s++;
            continue;
        }
        buf[n++] = *s++;
    }
    buf[n] = '\0';
    if (n == 0) return fail_at(ps, key, "a value was expected (number, true/false, "
                                        "\"string\" or [array of numbers])");
    const char *b = buf;
    int sign = 1;
    if (*b == '+' || *b == '-') {
        sign = *b == '-' ? -1 : 1;
        b++;
    }
    if (strcmp(b, "inf") == 0 || strcmp(b, "nan") == 0) {
        *value = b[0] == 'i' ? sign * INFINITY : NAN;
        *is_integer = 0;
        ps->p = s;
        return 0;
    }
    char *end = NULL;
    errno = 0;
    if (b[0] == '0' && (b[1] == 'x' || b[1] == 'o' || b[1] == 'b')) {
        if (b != buf) return fail_at(ps, key, "a sign before 0x/0o/0b is not TOML");
        int base = b[1] == 'x' ? 16 : b[1] == 'o' ? 8 : 2;
        /* strtoull would also take a sign or white space after the prefix ("0x-1") */
        if (hexval_in_base(b[2], base) < 0) return fail_at(ps, key, "invalid integer");
        unsigned long long v = strtoull(b + 2, &end, base);
        if (end == b + 2 || *end != '\0' || errno == ERANGE)
            return fail_at(ps, key, "invalid integer");
        *value = (double)v;
        *is_integer = 1;
        ps->p = s;
        return 0;
    }
    int has_point = strpbrk(b, ".eE") != NULL;
    for (const char *q = b; *q; q++)
        if (!(isdigit((unsigned char)*q) || *q == '.' || *q == 'e' || *q == 'E' ||
              ((*q == '+' || *q == '-') && q > b && (q[-1] == 'e' || q[-1] == 'E'))))
            return fail_at(ps, key, "invalid number (dates, times and other values are "
                                    "not supported by the standalone FMU's TOML reader)");
    if (!isdigit((unsigned char)b[0]))
        return fail_at(ps, key, "invalid number");
    if (b[0] == '0' && isdigit((unsigned char)b[1]))
        return fail_at(ps, key, "leading zeros are not allowed in TOML numbers");
    const char *dot = strchr(b, '.');
    if (dot != NULL && !(isdigit((unsigned char)dot[1]) && dot > b &&
                         isdigit((unsigned char)dot[-1])))
        return fail_at(ps, key, "a decimal point needs digits on both sides");
    double v = strtod(buf, &end);
    if (end == buf || *end != '\0') return fail_at(ps, key, "invalid number");
    *value = v;
    *is_integer = !has_point;
    ps->p = s;
    return 0;
}

static int push_value(double **values, int *count, int *cap, double v)
{
    if (*count >= MAX_ARRAY) return -1;
    if (*count == *cap) {
        int grown_cap = *cap ? *cap * 2 : 8;
        double *grown = realloc(*values, (size_t)grown_cap * sizeof(double));
        if (grown == NULL) return -1;
        *values = grown;
        *cap = grown_cap;
    }
    (*values)[(*count)++] = v;
    return 0;
}

/* an array of numbers, or of arrays of numbers (rows of equal length) */
static int parse_array(Parser *ps, const char *key, auvftc_toml_entry *e)
{
    int cap = 0, rows = 0, row_len = -1, nested = -1;
    ps->p++;                                     /* '[' */
    for (;;) {
        skip_ws_nl(ps);
        if (*ps->p == ']') {
            ps->p++;
            break;
        }
        if (*ps->p == '[') {
            if (nested == 0) goto mixed;
            nested = 1;
            ps->p++;
            int before = e->count;
            for (;;) {
                skip_ws_nl(ps);
                if (*ps->p == ']') {
                    ps->p++;
                    break;
                }
                if (*ps->p == '[')
                    return fail_at(ps, key, "arrays nested deeper than a matrix are not "
                                            "supported");
                if (*ps->p == '"' || *ps->p == '\'' || *ps->p == '{' || *ps->p == 't' ||
                    *ps->p == 'f')
                    return fail_at(ps, key, "only arrays of numbers are supported by the "
                                            "standalone FMU's TOML reader");
                double v;
                int is_int;
                if (parse_number(ps, key, &v, &is_int) != 0) return -1;
                if (push_value(&e->values, &e->count, &cap, v) != 0)
                    return fail_at(ps, key, "array too large");
                skip_ws_nl(ps);
                if (*ps->p == ',') ps->p++;
                else if (*ps->p != ']') return fail_at(ps, key, "',' or ']' expected");
            }
            int len = e->count - before;
            if (row_len >= 0 && len != row_len)
                return fail_at(ps, key, "the rows of a matrix must have equal lengths");
            row_len = len;
            rows++;
        } else {
            if (nested == 1) goto mixed;
            nested = 0;
            if (*ps->p == '"' || *ps->p == '\'' || *ps->p == '{' || *ps->p == 't' ||
                *ps->p == 'f')
                return fail_at(ps, key, "only arrays of numbers are supported by the "
                                        "standalone FMU's TOML reader");
            double v;
            int is_int;
            if (parse_number(ps, key, &v, &is_int) != 0) return -1;
            if (push_value(&e->values, &e->count, &cap, v) != 0)
                return fail_at(ps, key, "array too large");
        }
        skip_ws_nl(ps);
        if (*ps->p == ',') ps->p++;
        else if (*ps->p != ']') return fail_at(ps, key, "',' or ']' expected");
    }
    e->kind = AUVFTC_TOML_ARRAY;
    e->rows = nested == 1 ? rows : 0;
    return 0;
mixed:
    return fail_at(ps, key, "an array mixes numbers and arrays");
}

static void entry_clear(auvftc_toml_entry *e)
{
    free(e->string);
    free(e->values);
    e->string = NULL;
    e->values = NULL;
}

/* append name to a growing list of names (at most MAX_ENTRIES) */
static int push_name(Parser *ps, char (**list)[AUVFTC_TOML_KEY_LEN], int *n, int *cap,
                     const char *name)
{
    if (*n >= MAX_ENTRIES) return fail_at(ps, name, "more than 4096 tables");
    if (*n == *cap) {
        int grown_cap = *cap ? *cap * 2 : 8;
        char (*grown)[AUVFTC_TOML_KEY_LEN] = realloc(*list, (size_t)grown_cap * sizeof *grown);
        if (grown == NULL) return fail_at(ps, name, "out of memory");
        *list = grown;
        *cap = grown_cap;
    }
    snprintf((*list)[(*n)++], AUVFTC_TOML_KEY_LEN, "%s", name);
    return 0;
}

/* name is an inline table, or inside one, defined earlier (outside its braces) */
static const char *sealed_by(const Parser *ps, const char *name)
{
    for (int i = 0; i < ps->n_sealed; i++) {
        size_t a = strlen(ps->sealed[i]);
        if (strncmp(ps->sealed[i], name, a) == 0 && (name[a] == '\0' || name[a] == '.'))
            return ps->sealed[i];
    }
    return NULL;
}

static int add_entry(Parser *ps, auvftc_toml_entry *e)
{
    auvftc_toml *doc = ps->doc;
    /* the value's line has been consumed: a message names the line of the key (the
     * parse ends at any failure here, so the line count need not be restored) */
    const int next_line = ps->line;
    ps->line = e->line;
    const char *sealed = ps->inline_depth == 0 ? sealed_by(ps, e->key) : NULL;
    if (sealed != NULL) {
        char what[AUVFTC_TOML_KEY_LEN + 64];
        snprintf(what, sizeof what, "the inline table '%s' cannot be extended", sealed);
        entry_clear(e);
        return fail_at(ps, e->key, what);
    }
    for (int i = 0; i < doc->n; i++) {
        const char *k = doc->entries[i].key;
        size_t a = strlen(k), b = strlen(e->key);
        if (strcmp(k, e->key) == 0 ||
            (a < b && strncmp(k, e->key, a) == 0 && e->key[a] == '.') ||
            (b < a && strncmp(k, e->key, b) == 0 && k[b] == '.')) {
            entry_clear(e);
            return fail_at(ps, e->key, "defined twice (or both as a value and a table)");
        }
    }
    if (doc->n >= MAX_ENTRIES) {
        entry_clear(e);
        return fail_at(ps, e->key, "more than 4096 keys in one TOML text");
    }
    if (doc->n == doc->cap) {
        int cap = doc->cap ? doc->cap * 2 : 16;
        auvftc_toml_entry *grown = realloc(doc->entries, (size_t)cap * sizeof *grown);
        if (grown == NULL) {
            entry_clear(e);
            return fail_at(ps, e->key, "out of memory");
        }
        doc->entries = grown;
        doc->cap = cap;
    }
    doc->entries[doc->n++] = *e;
    ps->line = next_line;
    return 0;
}

static int parse_value(Parser *ps, const char *key, auvftc_toml_entry *e)
{
    skip_ws(ps);
    char ch = *ps->p;
    if (ch == '"' || ch == '\'') {
        ps->p++;
        if (parse_string_body(ps, ch, NULL, 0, &e->string, key) != 0) return -1;
        e->kind = AUVFTC_TOML_STRING;
        return 0;
    }
    if (ch == '[') return parse_array(ps, key, e);
    if (ch == '{')
        return fail_at(ps, key, "an inline table is not allowed here");
    if (strncmp(ps->p, "true", 4) == 0 && !is_bare(ps->p[4])) {
        ps->p += 4;
        e->kind = AUVFTC_TOML_BOOL;
        e->number = 1;
        return 0;
    }
    if (strncmp(ps->p, "false", 5) == 0 && !is_bare(ps->p[5])) {
        ps->p += 5;
        e->kind = AUVFTC_TOML_BOOL;
        e->number = 0;
        return 0;
    }
    e->kind = AUVFTC_TOML_NUMBER;
    return parse_number(ps, key, &e->number, &e->is_integer);
}

#define MAX_DEPTH 8

static int parse_inline_body(Parser *ps, const char *key, int depth);

/* key = { k = v, ... } (one line, as TOML says): entries "key.k"; nested up to
 * MAX_DEPTH levels */
static int parse_inline_table(Parser *ps, const char *key, int depth)
{
    if (depth >= MAX_DEPTH) return fail_at(ps, key, "inline tables nested too deeply");
    if (depth == 0) {
        const char *sealed = sealed_by(ps, key);
        if (sealed != NULL) {
            char what[AUVFTC_TOML_KEY_LEN + 64];
            snprintf(what, sizeof what, "the inline table '%s' cannot be extended", sealed);
            return fail_at(ps, key, what);
        }
        if (push_name(ps, &ps->sealed, &ps->n_sealed, &ps->cap_sealed, key) != 0) return -1;
    }
    ps->inline_depth++;
    int rc = parse_inline_body(ps, key, depth);
    ps->inline_depth--;
    return rc;
}

static int parse_inline_body(Parser *ps, const char *key, int depth)
{
    ps->p++;                                     /* '{' */
    skip_ws(ps);
    if (*ps->p == '}') {
        ps->p++;
        return 0;
    }
    for (;;) {
        auvftc_toml_entry e;
        memset(&e, 0, sizeof e);
        snprintf(e.key, sizeof e.key, "%s", key);
        if (parse_key(ps, e.key, sizeof e.key) != 0) return -1;
        skip_ws(ps);
        if (*ps->p != '=') return fail_at(ps, e.key, "'=' expected after a key");
        ps->p++;
        skip_ws(ps);
        e.line = ps->line;
        if (*ps->p == '{') {
            if (parse_inline_table(ps, e.key, depth + 1) != 0) return -1;
        } else {
            if (parse_value(ps, e.key, &e) != 0) {
                entry_clear(&e);
                return -1;
            }
            if (add_entry(ps, &e) != 0) return -1;
        }
        skip_ws(ps);
        if (*ps->p == ',') {
            ps->p++;
            skip_ws(ps);
            continue;
        }
        if (*ps->p == '}') {
            ps->p++;
            return 0;
        }
        return fail_at(ps, key, "',' or '}' expected in an inline table");
    }
}

/* the header [ps->table] just read: TOML allows each table to be declared once, and
 * not over a value ("a = 1" then "[a]" or "[a.b]") */
static int declare_table(Parser *ps)
{
    const char *t = ps->table;
    for (int i = 0; i < ps->n_tables; i++)
        if (strcmp(ps->tables[i], t) == 0)
            return fail_at(ps, t, "table declared twice");
    const char *sealed = sealed_by(ps, t);
    if (sealed != NULL) {
        char what[AUVFTC_TOML_KEY_LEN + 64];
        snprintf(what, sizeof what, "the inline table '%s' cannot be extended", sealed);
        return fail_at(ps, t, what);
    }
    for (int i = 0; i < ps->doc->n; i++) {
        const char *k = ps->doc->entries[i].key;
        size_t a = strlen(k);
        if (strncmp(k, t, a) == 0 && (t[a] == '\0' || t[a] == '.'))
            return fail_at(ps, t, "defined twice (or both as a value and a table)");
    }
    return push_name(ps, &ps->tables, &ps->n_tables, &ps->cap_tables, t);
}

void auvftc_toml_free(auvftc_toml *doc)
{
    if (doc == NULL) return;
    for (int i = 0; i < doc->n; i++) entry_clear(&doc->entries[i]);
    free(doc->entries);
    doc->entries = NULL;
    doc->n = doc->cap = 0;
}

/* TOML is UTF-8 text without control characters other than tab and new lines (CR only
 * before LF), in strings and comments too */
static int check_text(const char *text, auvftc_err *err)
{
    const unsigned char *p = (const unsigned char *)text;
    int line = 1;
    while (*p) {
        unsigned c = *p;
        int more = 0;
        if (c == '\n') {
            line++;
        } else if (c == '\r') {
            if (p[1] != '\n')
                return auvftc_fail(err, "line %d: a carriage return not followed by a new "
                                   "line", line);
        } else if ((c < 0x20 && c != '\t') || c == 0x7F) {
            return auvftc_fail(err, "line %d: control character U+%04X is not allowed in "
                               "TOML", line, c);
        } else if (c >= 0x80) {
            unsigned min;
            if ((c & 0xE0) == 0xC0) more = 1, min = 0x80, c &= 0x1F;
            else if ((c & 0xF0) == 0xE0) more = 2, min = 0x800, c &= 0x0F;
            else if ((c & 0xF8) == 0xF0) more = 3, min = 0x10000, c &= 0x07;
            else return auvftc_fail(err, "line %d: not UTF-8 text", line);
            for (int k = 1; k <= more; k++) {
                if ((p[k] & 0xC0) != 0x80) return auvftc_fail(err, "line %d: not UTF-8 text",
                                                             line);
                c = (c << 6) | (p[k] & 0x3F);
            }
            if (c < min || c > 0x10FFFF || (c >= 0xD800 && c <= 0xDFFF))
                return auvftc_fail(err, "line %d: not UTF-8 text", line);
        }
        p += 1 + more;
    }
    return 0;
}

int auvftc_toml_parse(const char *text, auvftc_toml *out, auvftc_err *err)
{
    Parser ps;
    memset(&ps, 0, sizeof ps);
    memset(out, 0, sizeof *out);
    ps.p = text ? text : "";
    ps.line = 1;
    ps.doc = out;
    ps.err = err;
    if (strlen(ps.p) > MAX_TEXT) return auvftc_fail(err, "TOML text larger than 4 MiB");
    if (check_text(ps.p, err) != 0) return -1;
    for (;;) {
        skip_ws_nl(&ps);
        if (*ps.p == '\0') {
            free(ps.tables);
            free(ps.sealed);
            return 0;
        }
        if (*ps.p == '[') {
            ps.p++;
            if (*ps.p == '[') {
                /* name the array of tables (the key the message must point at) */
                char name[AUVFTC_TOML_KEY_LEN] = "";
                ps.p++;
                if (parse_key(&ps, name, sizeof name) != 0) goto fail;
                fail_at(&ps, name, "arrays of tables ([[...]]) are not supported by the "
                                   "standalone FMU's TOML reader");
                goto fail;
            }
            ps.table[0] = '\0';
            if (parse_key(&ps, ps.table, sizeof ps.table) != 0) goto fail;
            skip_ws(&ps);
            if (*ps.p != ']') {
                fail_at(&ps, ps.table, "']' expected after a table name");
                goto fail;
            }
            ps.p++;
            if (declare_table(&ps) != 0) goto fail;
            if (end_of_line(&ps, ps.table) != 0) goto fail;
            continue;
        }
        auvftc_toml_entry e;
        memset(&e, 0, sizeof e);
        if (ps.table[0] != '\0') snprintf(e.key, sizeof e.key, "%s", ps.table);
        if (parse_key(&ps, e.key, sizeof e.key) != 0) goto fail;
        skip_ws(&ps);
        if (*ps.p != '=') {
            fail_at(&ps, e.key, "'=' expected after a key");
            goto fail;
        }
        ps.p++;
        e.line = ps.line;
        skip_ws(&ps);
        if (*ps.p == '{') {
            if (parse_inline_table(&ps, e.key, 0) != 0) goto fail;
            if (end_of_line(&ps, e.key) != 0) goto fail;
            continue;
        }
        if (parse_value(&ps, e.key, &e) != 0) {
            entry_clear(&e);
            goto fail;
        }
        if (end_of_line(&ps, e.key) != 0) {
            entry_clear(&e);
            goto fail;
        }
        if (add_entry(&ps, &e) != 0) goto fail;
    }
fail:
    free(ps.tables);
    free(ps.sealed);
    auvftc_toml_free(out);
    return -1;
}

const auvftc_toml_entry *auvftc_toml_get(const auvftc_toml *doc, const char *key)
{
    for (int i = 0; i < doc->n; i++)
        if (strcmp(doc->entries[i].key, key) == 0) return &doc->entries[i];
    return NULL;
}

char *auvftc_read_file(const char *path, auvftc_err *err)
{
    FILE *fh = fopen(path, "rb");
    if (fh == NULL) {
        auvftc_fail(err, "cannot open '%s'", path);
        return NULL;
    }
    size_t cap = 4096, len = 0;
    char *buf = malloc(cap + 1);
    while (buf != NULL) {
        size_t got = fread(buf + len, 1, cap - len, fh);
        len += got;
        if (got == 0) break;
        if (len == cap) {
            if (cap >= MAX_TEXT) {
                free(buf);
                buf = NULL;
                auvftc_fail(err, "'%s' is larger than 4 MiB", path);
                break;
            }
            char *grown = realloc(buf, cap * 2 + 1);
            if (grown == NULL) {
                free(buf);
                buf = NULL;
                break;
            }
            buf = grown;
            cap *= 2;
        }
    }
    fclose(fh);
    if (buf == NULL) {
        if (err && err->text[0] == '\0') auvftc_fail(err, "out of memory reading '%s'", path);
        return NULL;
    }
    buf[len] = '\0';
    if (strlen(buf) != len) {
        free(buf);
        auvftc_fail(err, "'%s' contains a NUL byte: not a TOML text file", path);
        return NULL;
    }
    return buf;
}
