/* starts.c: packaged parameter start values (resources/helixcosim_starts.json, written by
 * helixcosim export-ssp beside the same values in the model description's start attributes),
 * applied at instantiation as the pythonfmu glue does (TableSlave._apply_packaged_starts), so
 * that a package runs with its parameter values in a host that applies no parameter bindings.
 * The file is one flat JSON object {name: number | true | false | "string"}. */
#include <ctype.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "instance.h"

#define STARTS_FILE "helixcosim_starts.json"
#define MAX_STARTS_BYTES (1 << 20)

typedef struct { const char *p, *end; } cursor;

static void skip(cursor *c) { while (c->p < c->end && isspace((unsigned char)*c->p)) c->p++; }

/* a JSON string (escapes \" \\ \/ \n \t only) into out; 0 when malformed */
static int json_string(cursor *c, char *out, size_t n)
{
    size_t o = 0;
    skip(c);
    if (c->p >= c->end || *c->p != '"') return 0;
    for (c->p++; c->p < c->end && *c->p != '"'; c->p++) {
        char ch = *c->p;
        if (ch == '\\' && c->p + 1 < c->end) {
            ch = *++c->p;
            ch = ch == 'n' ? '\n' : ch == 't' ? '\t' : ch;
        }
        if (o + 1 >= n) return 0;
        out[o++] = ch;
    }
    if (c->p >= c->end) return 0;
    c->p++;
    out[o] = '\0';
    return 1;
}

/* the resource folder of a resource location: "file:///a/b" (FMI 2, %XX decoded) or a path */
static void resource_path(const char *loc, char *out, size_t n)
{
    size_t o = 0;
    if (strncmp(loc, "file://", 7) == 0) {
        loc += 7;
        if (strncmp(loc, "localhost/", 10) == 0) loc += 9;
    } else if (strncmp(loc, "file:", 5) == 0) {
        loc += 5;
    }
    for (; *loc && o + 1 < n; loc++) {
        if (loc[0] == '%' && isxdigit((unsigned char)loc[1]) && isxdigit((unsigned char)loc[2])) {
            char hex[3] = {loc[1], loc[2], 0};
            out[o++] = (char)strtol(hex, NULL, 16);
            loc += 2;
        } else {
            out[o++] = *loc;
        }
    }
    out[o] = '\0';
}

static int apply_one(Instance *I, const char *name, cursor *c, char *why, size_t n)
{
    int vr = -1;
    char sval[HV_STRLEN];
    for (int j = 0; j < HV_NV; j++)
        if (strcmp(HV_VARS[j].name, name) == 0) vr = j;
    if (vr < 0) { snprintf(why, n, "KeyError: '%s'", name); return 0; }
    const hv_var *v = &HV_VARS[vr];
    if (v->causality != HV_PARAMETER) {
        snprintf(why, n, "ValueError: %s is %s, not a parameter", name,
                 v->causality == HV_INPUT ? "an input" : "an output");
        return 0;
    }
    skip(c);
    if (c->p < c->end && *c->p == '"') {
        if (!json_string(c, sval, sizeof sval) || v->type != HV_STRING) {
            snprintf(why, n, "ValueError: %s: a string value for a %s variable (or longer than %d bytes)",
                     name, v->type == HV_STRING ? "String" : "non-String", HV_STRLEN - 1);
            return 0;
        }
        strcpy(I->st.s[vr], sval);
        return 1;
    }
    if (c->end - c->p >= 4 && (strncmp(c->p, "true", 4) == 0 || strncmp(c->p, "fals", 4) == 0)) {
        int val = *c->p == 't';
        c->p += val ? 4 : 5;
        if (v->type == HV_STRING) { snprintf(why, n, "ValueError: %s: a boolean for a String", name); return 0; }
        if (v->type == HV_REAL) I->st.r[vr] = val; else I->st.i[vr] = val;
        return 1;
    }
    char *stop;
    double x = strtod(c->p, &stop);
    if (stop == c->p || stop > c->end || v->type == HV_STRING) {
        snprintf(why, n, "ValueError: %s: expected a %s value", name, v->type == HV_STRING ? "string" : "number");
        return 0;
    }
    c->p = stop;
    if (v->type == HV_REAL) I->st.r[vr] = x;
    else if (v->type == HV_BOOLEAN) I->st.i[vr] = x != 0.0;
    else I->st.i[vr] = (int32_t)x;
    return 1;
}

void inst_apply_packaged_starts(Instance *I, const char *resource_location)
{
    char dir[4096], path[4200], why[HP_MSG] = "";
    if (!resource_location || !*resource_location) return;
    resource_path(resource_location, dir, sizeof dir);
    size_t len = strlen(dir);
    snprintf(path, sizeof path, "%s%s%s", dir, len && dir[len - 1] == '/' ? "" : "/", STARTS_FILE);
    FILE *f = fopen(path, "rb");
    if (!f) return;  /* no packaged starts */
    char *buf = malloc(MAX_STARTS_BYTES);
    size_t n = buf ? fread(buf, 1, MAX_STARTS_BYTES, f) : 0;
    fclose(f);
    cursor c = {buf, buf + n};
    int ok = buf != NULL && n < MAX_STARTS_BYTES;
    if (ok) {
        skip(&c);
        ok = c.p < c.end && *c.p++ == '{';
        skip(&c);
        if (ok && c.p < c.end && *c.p == '}') c.p++;
        else while (ok) {
            char name[256];
            ok = json_string(&c, name, sizeof name);
            skip(&c);
            ok = ok && c.p < c.end && *c.p++ == ':';
            if (!ok) break;
            if (!apply_one(I, name, &c, why, sizeof why)) { ok = 0; break; }
            skip(&c);
            if (c.p < c.end && *c.p == ',') { c.p++; continue; }
            ok = c.p < c.end && *c.p == '}';
            break;
        }
    }
    free(buf);
    if (!ok) {
        if (!why[0]) snprintf(why, sizeof why, "ValueError: not a flat JSON object of start values");
        inst_refuse(I, "Instantiate", 1, "cannot apply the packaged start values %s: %s", path, why);
    }
}
