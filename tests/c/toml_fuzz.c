/* A fuzz driver for the standalone FMUs' TOML subset parser (auvftc_toml.c), used by
 * tests/test_standalone_fuzz.py. Compiled with auvftc_toml.c and auvftc_core.c, plain
 * or under -fsanitize=address,undefined.
 *
 *   toml_fuzz [--dump]           inputs framed on stdin: "<length>\n<length bytes>"...
 *   toml_fuzz [--dump] --file P  the file P through auvftc_read_file, then parsed
 *
 * Each input is copied into a heap block of exactly length + 1 bytes (the text and its
 * NUL), so that a read past the terminator is a heap overflow the sanitizer sees. The
 * parser takes a C string (as the FMU's String parameters are): an input with a NUL
 * byte is parsed up to it. Per input one line, flushed before the next input starts (so
 * that a crash or a hang is attributed to the input after the last line):
 *
 *   OK <entries>        or        ERR <message>
 *
 * --dump: after OK, one line per entry, tab-separated: key as hex, kind (number, bool,
 * string, array), line, number (%.17g), is_integer, string as hex ("-" if none), count,
 * rows, then the array's numbers (%.17g).
 *
 * Exit status: 0 when every input was answered (OK or ERR), 1 on a usage or framing
 * error, 2 if a successful parse returned an entry that breaks the header's contract
 * (a key not NUL-terminated within AUVFTC_TOML_KEY_LEN, an array without values, rows
 * not dividing count).
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "auvftc_toml.h"

static void hex(const char *s)
{
    if (s == NULL) {
        fputs("-", stdout);
        return;
    }
    if (*s == '\0') fputs("=", stdout);          /* the empty string */
    for (; *s; s++) printf("%02x", (unsigned char)*s);
}

static const char *const KINDS[] = {"number", "bool", "string", "array"};

/* 0 if the entry keeps the header's promises, else 2 */
static int check_entry(const auvftc_toml_entry *e)
{
    if (memchr(e->key, '\0', sizeof e->key) == NULL) return 2;
    if ((int)e->kind < 0 || (int)e->kind > AUVFTC_TOML_ARRAY) return 2;
    if (e->kind == AUVFTC_TOML_STRING && e->string == NULL) return 2;
    if (e->kind == AUVFTC_TOML_ARRAY) {
        if (e->count < 0 || (e->count > 0 && e->values == NULL)) return 2;
        if (e->rows < 0 || (e->rows > 0 && e->count % e->rows != 0)) return 2;
    }
    if (e->line < 1) return 2;
    return 0;
}

static int report(const char *text, int dump)
{
    auvftc_toml doc;
    auvftc_err err;
    err.text[0] = '\0';
    int status = 0;
    if (auvftc_toml_parse(text, &doc, &err) != 0) {
        /* the contract: on failure `out` is empty, nothing to free */
        if (doc.n != 0 || doc.entries != NULL) status = 2;
        for (char *p = err.text; *p; p++)
            if (*p == '\n' || *p == '\r') *p = ' ';
        printf("ERR %s\n", err.text[0] ? err.text : "(no message)");
    } else {
        printf("OK %d\n", doc.n);
        for (int i = 0; i < doc.n; i++) {
            const auvftc_toml_entry *e = &doc.entries[i];
            if (check_entry(e)) status = 2;
            if (!dump) continue;
            hex(e->key);
            printf("\t%s\t%d\t%.17g\t%d\t", KINDS[e->kind], e->line, e->number,
                   e->is_integer);
            hex(e->kind == AUVFTC_TOML_STRING ? e->string : NULL);
            printf("\t%d\t%d", e->count, e->rows);
            for (int k = 0; k < e->count; k++) printf("\t%.17g", e->values[k]);
            printf("\n");
        }
        /* the lookups the units use, on every key the parse returned */
        for (int i = 0; i < doc.n; i++)
            if (auvftc_toml_get(&doc, doc.entries[i].key) != &doc.entries[i]) status = 2;
        auvftc_toml_free(&doc);
    }
    fflush(stdout);
    return status;
}

int main(int argc, char **argv)
{
    int dump = 0, a = 1;
    const char *file = NULL;
    for (; a < argc; a++) {
        if (strcmp(argv[a], "--dump") == 0) dump = 1;
        else if (strcmp(argv[a], "--file") == 0 && a + 1 < argc) file = argv[++a];
        else {
            fprintf(stderr, "usage: %s [--dump] [--file PATH]\n", argv[0]);
            return 1;
        }
    }
    if (file != NULL) {
        auvftc_err err;
        err.text[0] = '\0';
        char *text = auvftc_read_file(file, &err);
        if (text == NULL) {
            printf("ERR %s\n", err.text);
            return 0;
        }
        int status = report(text, dump);
        free(text);
        return status;
    }
    int status = 0;
    unsigned long length;
    while (fscanf(stdin, "%lu", &length) == 1) {
        if (fgetc(stdin) != '\n') {
            fprintf(stderr, "framing: a new line must follow the length\n");
            return 1;
        }
        char *text = malloc(length + 1);
        if (text == NULL) return 1;
        if (fread(text, 1, length, stdin) != length) {
            fprintf(stderr, "framing: %lu bytes announced, fewer given\n", length);
            free(text);
            return 1;
        }
        text[length] = '\0';
        if (report(text, dump)) status = 2;
        free(text);
    }
    return status;
}
