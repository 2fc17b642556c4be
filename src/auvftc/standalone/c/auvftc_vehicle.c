/* Vehicle model files for the standalone FMUs (auvftc_vehicle.h). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "auvftc_toml.h"
#include "auvftc_vehicle.h"

#define PI 3.14159265358979323846

static int file_exists(const char *path)
{
    FILE *fh = fopen(path, "rb");
    if (fh == NULL) return 0;
    fclose(fh);
    return 1;
}

static int ends_with(const char *s, const char *suffix)
{
    size_t a = strlen(s), b = strlen(suffix);
    return a >= b && strcmp(s + a - b, suffix) == 0;
}

/* auvftc.fmi.slave.AuvftcSlave.model_path: an existing path, else <name>.toml in the
 * bundled resources/models */
static int model_file(const char *model, const char *resources, char *path, size_t size)
{
    if (model[0] != '\0' && file_exists(model)) {
        snprintf(path, size, "%s", model);
        return 0;
    }
    snprintf(path, size, "%s/models/%s%s", resources, model,
             ends_with(model, ".toml") ? "" : ".toml");
    return file_exists(path) ? 0 : -1;
}

static const char *const TOP_KEYS[] = {"name", "description", "mass", "damping", "limits"};
static const char *const TABLE_KEYS[] = {"mass.M", "damping.D_lin", "damping.D_quad",
                                         "limits.tau_min", "limits.tau_max",
                                         "limits.r_max", "limits.psi_max"};

static int known_key(const char *key)
{
    for (size_t i = 0; i < sizeof TABLE_KEYS / sizeof TABLE_KEYS[0]; i++)
        if (strcmp(key, TABLE_KEYS[i]) == 0) return 1;
    return strcmp(key, "name") == 0 || strcmp(key, "description") == 0;
}

static int array_of(const auvftc_toml *doc, const char *key, int rows, int count,
                    double *out, const char *where, auvftc_err *err)
{
    const auvftc_toml_entry *e = auvftc_toml_get(doc, key);
    if (e == NULL) return auvftc_fail(err, "%s: missing required key '%s'", where, key);
    if (e->kind != AUVFTC_TOML_ARRAY || e->count != count || e->rows != rows)
        return auvftc_fail(err, "%s: '%s' must have shape %s, got %s", where, key,
                           rows ? "(3, 3)" : "(3,)",
                           e->kind == AUVFTC_TOML_ARRAY ? "another shape" : "a scalar");
    for (int i = 0; i < count; i++) {
        if (!isfinite(e->values[i]))
            return auvftc_fail(err, "%s: '%s' must be finite", where, key);
        out[i] = e->values[i];
    }
    return 0;
}

static int positive_or_default(const auvftc_toml *doc, const char *key, double fallback,
                               double *out, const char *where, auvftc_err *err)
{
    const auvftc_toml_entry *e = auvftc_toml_get(doc, key);
    if (e == NULL) {
        *out = fallback;
        return 0;
    }
    if (e->kind != AUVFTC_TOML_NUMBER)
        return auvftc_fail(err, "%s: '%s' must be a number", where, key);
    if (!isfinite(e->number) || !(e->number > 0))
        return auvftc_fail(err, "%s: '%s' must be in (0, inf], got %.17g", where, key,
                           e->number);
    *out = e->number;
    return 0;
}

int auvftc_load_vehicle(const char *model, const char *resources, auvftc_vehicle *out,
                        auvftc_err *err)
{
    char path[4096];
    if (model_file(model, resources, path, sizeof path) != 0)
        return auvftc_fail(err, "parameter 'model' = '%s': file not found: '%s' (give an "
                           "existing TOML file or a bundled model: thesis_code, "
                           "thesis_text)", model, path);
    char *text = auvftc_read_file(path, err);
    if (text == NULL) return -1;
    auvftc_toml doc;
    auvftc_err perr;
    perr.text[0] = '\0';
    int rc = auvftc_toml_parse(text, &doc, &perr);
    free(text);
    if (rc != 0)
        return auvftc_fail(err, "parameter 'model' = '%s': '%s' is not valid TOML: %s",
                           model, path, perr.text);
    rc = -1;
    for (int i = 0; i < doc.n; i++) {
        const char *key = doc.entries[i].key;
        if (!known_key(key)) {
            char top[AUVFTC_TOML_KEY_LEN];
            snprintf(top, sizeof top, "%s", key);
            top[strcspn(top, ".")] = '\0';
            int is_top = 0;
            for (size_t k = 0; k < sizeof TOP_KEYS / sizeof TOP_KEYS[0]; k++)
                is_top |= strcmp(top, TOP_KEYS[k]) == 0;
            if (!is_top)
                auvftc_fail(err, "parameter 'model' = '%s': %s: unknown key '%s'; allowed "
                            "keys: damping, description, limits, mass, name", model, path,
                            top);
            else
                auvftc_fail(err, "parameter 'model' = '%s': %s: unknown key '%s'", model,
                            path, key);
            goto done;
        }
    }
    char where[4200];
    snprintf(where, sizeof where, "parameter 'model' = '%s': %s", model, path);
    memset(out, 0, sizeof *out);
    if (array_of(&doc, "mass.M", 3, 9, out->M, where, err) != 0) goto done;
    if (array_of(&doc, "damping.D_lin", 3, 9, out->D_lin, where, err) != 0) goto done;
    if (auvftc_toml_get(&doc, "damping.D_quad") != NULL &&
        array_of(&doc, "damping.D_quad", 0, 3, out->D_quad, where, err) != 0) goto done;
    if (array_of(&doc, "limits.tau_min", 0, 3, out->tau_min, where, err) != 0) goto done;
    if (array_of(&doc, "limits.tau_max", 0, 3, out->tau_max, where, err) != 0) goto done;
    if (positive_or_default(&doc, "limits.r_max", PI / 6, &out->r_max, where, err) != 0)
        goto done;
    if (positive_or_default(&doc, "limits.psi_max", 2 * PI, &out->psi_max, where, err) != 0)
        goto done;
    rc = auvftc_check_vehicle(out, where, err);
done:
    auvftc_toml_free(&doc);
    return rc;
}

/* the smallest eigenvalue of a symmetric 3x3 matrix is >= 0 (> 0 when strict):
 * Sylvester's criterion on all principal minors for semi-definiteness */
static int psd3(const double *A, int strict)
{
    const double a = A[0], b = A[1], c = A[2], d = A[4], e = A[5], f = A[8];
    const double m2_12 = a * d - b * b, m2_13 = a * f - c * c, m2_23 = d * f - e * e;
    const double det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c);
    const double scale = fmax(fabs(a), fmax(fabs(d), fabs(f)));
    const double tol = strict ? 0.0 : -1e-12 * scale * scale * scale;
    if (strict) return a > 0 && m2_12 > 0 && det > 0;
    return a >= -1e-12 * scale && d >= -1e-12 * scale && f >= -1e-12 * scale &&
           m2_12 >= -1e-12 * scale * scale && m2_13 >= -1e-12 * scale * scale &&
           m2_23 >= -1e-12 * scale * scale && det >= tol;
}

int auvftc_check_vehicle(const auvftc_vehicle *v, const char *where, auvftc_err *err)
{
    const double *M = v->M;
    for (int i = 0; i < 9; i++)
        if (!isfinite(M[i]) || !isfinite(v->D_lin[i]))
            return auvftc_fail(err, "vehicle '%s': 'M' and 'D_lin' must be finite 3x3 "
                               "matrices", where);
    if (M[1] != 0 || M[2] != 0 || M[3] != 0 || M[6] != 0)
        return auvftc_fail(err, "vehicle '%s': 'M' must have the 3-DOF structure "
                           "(M[1,2] = M[1,3] = 0)", where);
    double amax = 0;
    for (int i = 0; i < 9; i++) amax = fmax(amax, fabs(M[i]));
    if (fabs(M[5] - M[7]) > 1e-12 * fmax(1.0, amax))
        return auvftc_fail(err, "vehicle '%s': 'M' must be symmetric", where);
    if (!(M[0] > 0 && M[4] > 0 && M[8] > 0))
        return auvftc_fail(err, "vehicle '%s': 'M' diagonal (masses m11, m22, m33) must "
                           "be positive", where);
    if (!psd3(M, 1))
        return auvftc_fail(err, "vehicle '%s': 'M' must be positive definite", where);
    double S[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            S[3 * i + j] = 0.5 * (v->D_lin[3 * i + j] + v->D_lin[3 * j + i]);
    if (!psd3(S, 0))
        return auvftc_fail(err, "vehicle '%s': 'D_lin' must be dissipative (symmetric "
                           "part positive semi-definite)", where);
    for (int i = 0; i < 3; i++)
        if (!isfinite(v->D_quad[i]) || v->D_quad[i] < 0)
            return auvftc_fail(err, "vehicle '%s': 'D_quad' must be 3 finite non-negative "
                               "values", where);
    for (int i = 0; i < 3; i++)
        if (!(v->tau_min[i] < v->tau_max[i]))
            return auvftc_fail(err, "vehicle '%s': 'tau_min' < 'tau_max' required "
                               "elementwise", where);
    if (!(v->r_max > 0 && v->psi_max > 0))
        return auvftc_fail(err, "vehicle '%s': 'r_max' and 'psi_max' must be positive",
                           where);
    return 0;
}
