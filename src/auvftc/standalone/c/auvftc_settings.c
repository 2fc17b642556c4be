/* Settings from the `settings` text and the explicitly set parameters
 * (auvftc_settings.h; the order of auvftc.fmi.binder.SettingsBinder.build). */
#include <stdio.h>
#include <string.h>

#include "auvftc_settings.h"
#include "auvftc_toml.h"

#define IN_SETTINGS " (in parameter 'settings')"

static int find_field(const auvftc_settings_api *api, const char *key,
                      auvftc_setting_info *info)
{
    for (size_t i = 0; i < api->n_fields; i++) {
        api->field(i, info);
        if (strcmp(info->key, key) == 0) return 1;
    }
    return 0;
}

/* the setter's message, prefixed with the key as the text gave it */
static int text_error(auvftc_err *err, const char *key, const auvftc_err *why)
{
    return auvftc_fail(err, "'%s'%s: %s", key, IN_SETTINGS, why->text);
}

static int apply_entry(void *cfg, const auvftc_settings_api *api,
                       const auvftc_toml_entry *e, auvftc_err *err)
{
    auvftc_setting_info info;
    auvftc_err why;
    why.text[0] = '\0';
    if (!find_field(api, e->key, &info))
        return auvftc_fail(err, "parameter 'settings': unknown key '%s' (line %d)", e->key,
                           e->line);
    int rc = 0;
    switch (info.type) {
    case AUVFTC_SET_REAL:
        if (e->kind == AUVFTC_TOML_NUMBER)
            rc = api->set_real(cfg, e->key, &e->number, 1, &why);
        else if (e->kind == AUVFTC_TOML_ARRAY)
            rc = api->set_real(cfg, e->key, e->values, e->count, &why);
        else
            return auvftc_fail(err, "'%s'%s must be a number or an array of numbers",
                               e->key, IN_SETTINGS);
        break;
    case AUVFTC_SET_INT:
        if (e->kind != AUVFTC_TOML_NUMBER || !e->is_integer)
            return auvftc_fail(err, "'%s'%s must be an integer", e->key, IN_SETTINGS);
        if (!(e->number >= -2147483648.0 && e->number <= 2147483647.0))
            return auvftc_fail(err, "'%s'%s = %.17g is out of the integer range", e->key,
                               IN_SETTINGS, e->number);
        rc = api->set_int(cfg, e->key, (int)e->number, &why);
        break;
    case AUVFTC_SET_BOOL:
        if (e->kind != AUVFTC_TOML_BOOL)
            return auvftc_fail(err, "'%s'%s must be true or false", e->key, IN_SETTINGS);
        rc = api->set_int(cfg, e->key, (int)e->number, &why);
        break;
    default:
        if (e->kind != AUVFTC_TOML_STRING)
            return auvftc_fail(err, "'%s'%s must be a string", e->key, IN_SETTINGS);
        rc = api->set_choice(cfg, e->key, e->string, &why);
        break;
    }
    return rc != 0 ? text_error(err, e->key, &why) : 0;
}

static int apply_text(void *cfg, const auvftc_settings_api *api, const char *text,
                      auvftc_err *err)
{
    auvftc_toml doc;
    auvftc_err why;
    why.text[0] = '\0';
    if (auvftc_toml_parse(text, &doc, &why) != 0)
        return auvftc_fail(err, "parameter 'settings' is not TOML the standalone FMU can "
                           "read: %s", why.text);
    int rc = 0;
    const auvftc_toml_entry *preset = auvftc_toml_get(&doc, "preset");
    if (preset != NULL) {
        if (preset->kind != AUVFTC_TOML_STRING)
            rc = auvftc_fail(err, "'preset'%s must be a string", IN_SETTINGS);
        else if (api->preset(cfg, preset->string, &why) != 0)
            rc = auvftc_fail(err, "'preset'%s: %s", IN_SETTINGS, why.text);
    }
    /* a nested table given in the text replaces the preset's, from its own defaults */
    for (int i = 0; rc == 0 && i < doc.n && api->reset_table != NULL; i++) {
        const char *dot = strchr(doc.entries[i].key, '.');
        if (dot == NULL) continue;
        char table[AUVFTC_TOML_KEY_LEN];
        snprintf(table, sizeof table, "%.*s", (int)(dot - doc.entries[i].key),
                 doc.entries[i].key);
        int seen = 0;
        for (int j = 0; j < i; j++)
            seen |= strncmp(doc.entries[j].key, table, strlen(table)) == 0 &&
                    doc.entries[j].key[strlen(table)] == '.';
        if (!seen) api->reset_table(cfg, table);
    }
    for (int i = 0; rc == 0 && i < doc.n; i++)
        if (strcmp(doc.entries[i].key, "preset") != 0)
            rc = apply_entry(cfg, api, &doc.entries[i], err);
    auvftc_toml_free(&doc);
    return rc;
}

/* the parameters the host set, over the text (SettingsBinder.build's overrides) */
static int apply_parameters(void *cfg, const auvftc_settings_api *api,
                            const auvftc_store *s, auvftc_err *err)
{
    char name[AUVFTC_TOML_KEY_LEN + 16];
    auvftc_err why;
    for (size_t f = 0; f < api->n_fields; f++) {
        auvftc_setting_info info;
        api->field(f, &info);
        if (!info.fmu_parameter) continue;
        why.text[0] = '\0';
        if (info.count == 1 && info.rows == 0) {
            int i = auvftc_find(s, info.key);
            if (i < 0) return auvftc_fail(err, "internal: no FMU parameter '%s'", info.key);
            if (!s->set[i]) continue;
            int rc;
            if (info.type == AUVFTC_SET_REAL)
                rc = api->set_real(cfg, info.key, &s->num[i], 1, &why);
            else if (info.type == AUVFTC_SET_CHOICE)
                rc = api->set_choice(cfg, info.key, auvftc_str(s, i), &why);
            else
                rc = api->set_int(cfg, info.key, (int)s->num[i], &why);
            if (rc != 0) return auvftc_fail(err, "parameter '%s': %s", info.key, why.text);
            continue;
        }
        const int n = info.rows ? info.rows : info.count;
        for (int k = 0; k < n; k++) {
            snprintf(name, sizeof name, "%s[%d]", info.key, k + 1);
            int i = auvftc_find(s, name);
            if (i < 0) return auvftc_fail(err, "internal: no FMU parameter '%s'", name);
            if (!s->set[i]) continue;
            if (api->set_diag(cfg, info.key, k, s->num[i], &why) != 0)
                return auvftc_fail(err, "parameter '%s': %s", name, why.text);
        }
    }
    return 0;
}

int auvftc_apply_settings(void *cfg, const auvftc_settings_api *api, const auvftc_store *s,
                          auvftc_err *err)
{
    int i = auvftc_find(s, "settings");
    const char *text = i >= 0 ? auvftc_str(s, i) : "";
    if (text[0] != '\0' && apply_text(cfg, api, text, err) != 0) return -1;
    return apply_parameters(cfg, api, s, err);
}
