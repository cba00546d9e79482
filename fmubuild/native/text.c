#define _GNU_SOURCE 1
#include "text.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

char *sarc_format(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    char *out = NULL;
    int n = vasprintf(&out, fmt, ap);
    va_end(ap);
    return n < 0 ? NULL : out;
}

long sarc_utf8_error(const char *s)
{
    const unsigned char *p = (const unsigned char *)s;
    for (size_t i = 0; p[i] != 0;) {
        unsigned c = p[i];
        size_t len;
        unsigned min, cp;
        if (c < 0x80) {
            i++;
            continue;
        } else if (c >= 0xC2 && c <= 0xDF) {
            len = 2, min = 0x80, cp = c & 0x1F;
        } else if (c >= 0xE0 && c <= 0xEF) {
            len = 3, min = 0x800, cp = c & 0x0F;
        } else if (c >= 0xF0 && c <= 0xF4) {
            len = 4, min = 0x10000, cp = c & 0x07;
        } else {
            return (long)i;
        }
        for (size_t k = 1; k < len; k++) {
            if ((p[i + k] & 0xC0) != 0x80) /* also stops at the terminating NUL */
                return (long)i;
            cp = cp << 6 | (p[i + k] & 0x3F);
        }
        if (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF))
            return (long)i;
        i += len;
    }
    return -1;
}

int sarc_is_dir(const char *p)
{
    struct stat st;
    return stat(p, &st) == 0 && S_ISDIR(st.st_mode);
}

char *sarc_join(const char *folder, const char *file) { return sarc_format("%s/%s", folder, file); }

char *sarc_read_line(const char *folder, const char *file)
{
    char *path = sarc_join(folder, file);
    FILE *f = path != NULL ? fopen(path, "r") : NULL;
    free(path);
    if (f == NULL)
        return NULL;
    char *line = NULL;
    size_t cap = 0;
    ssize_t got = getline(&line, &cap, f);
    fclose(f);
    if (got <= 0) {
        free(line);
        return NULL;
    }
    line[strcspn(line, "\r\n")] = '\0';
    if (line[0] == '\0') {
        free(line);
        return NULL;
    }
    return line;
}

int sarc_read_resources(const char *folder, const char *guid_file, const char *launch_file, char **script,
                        char **guid, char **launch, char **why)
{
    *script = *guid = *launch = NULL;
    *script = sarc_read_line(folder, "slavemodule.txt");
    if (*script == NULL) {
        *why = sarc_format("the resources folder %s has no slavemodule.txt (it is not this FMU's resources, or the FMU "
                           "was not unzipped whole)", folder);
        return 0;
    }
    char *file = sarc_format("%s/%s.py", folder, *script);
    int readable = file != NULL && access(file, R_OK) == 0;
    free(file);
    if (!readable) {
        *why = sarc_format("the resources folder %s has no readable %s.py, the script slavemodule.txt names (the FMU "
                           "was not unzipped whole)", folder, *script);
        return 0;
    }
    const char *const files[] = {guid_file, launch_file};
    char **into[] = {guid, launch};
    for (size_t i = 0; i < 2; i++) {
        *into[i] = sarc_read_line(folder, files[i]);
        if (*into[i] == NULL) {
            *why = sarc_format("the resources folder %s has no %s (written by the build): the FMU is incomplete or was "
                               "not built by fmubuild", folder, files[i]);
            return 0;
        }
    }
    return 1;
}

char *sarc_escape_percent(const char *text)
{
    size_t len = strlen(text), pct = 0;
    for (const char *p = text; *p; p++)
        pct += *p == '%';
    char *escaped = malloc(len + pct + 1);
    if (escaped == NULL)
        return NULL;
    char *o = escaped;
    for (const char *p = text; *p; p++) {
        *o++ = *p;
        if (*p == '%')
            *o++ = '%';
    }
    *o = '\0';
    return escaped;
}

char *sarc_dirname(const char *path)
{
    const char *slash = strrchr(path, '/');
    return slash != NULL ? strndup(path, (size_t)(slash - path)) : NULL;
}

char *sarc_stem(const char *path, const char *suffix)
{
    const char *slash = strrchr(path, '/');
    const char *base = slash != NULL ? slash + 1 : path;
    size_t len = strlen(base), sl = strlen(suffix);
    if (len > sl && strcmp(base + len - sl, suffix) == 0)
        len -= sl;
    return strndup(base, len);
}

static int hex(int ch)
{
    if (ch >= '0' && ch <= '9')
        return ch - '0';
    if (ch >= 'a' && ch <= 'f')
        return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F')
        return ch - 'A' + 10;
    return -1;
}

/* The %XX of path[0, len) decoded to bytes; NULL for a malformed '%' or %00 (*bad = 1) or no memory. */
static char *percent_decoded(const char *path, size_t len, int *bad)
{
    char *out = malloc(len + 1);
    if (out == NULL)
        return NULL;
    size_t k = 0;
    for (size_t i = 0; i < len; i++) {
        if (path[i] != '%') {
            out[k++] = path[i];
            continue;
        }
        int hi = i + 2 < len ? hex((unsigned char)path[i + 1]) : -1;
        int lo = hi >= 0 ? hex((unsigned char)path[i + 2]) : -1;
        if (lo < 0 || (hi == 0 && lo == 0)) { /* not %XX, or %00: no file name holds a NUL */
            *bad = 1;
            free(out);
            return NULL;
        }
        out[k++] = (char)(hi << 4 | lo);
        i += 2;
    }
    out[k] = '\0';
    return out;
}

/* RFC 3986 / RFC 8089: file:///abs, file:/abs and file://localhost/abs (scheme and host in any case); the
 * path ends at '?' or '#' and its %XX are decoded to bytes (UTF-8 for non-ASCII names, as Python's
 * Path.as_uri and libcosim write them). Some hosts write the path unencoded ("file:///tmp/Plant (1)"):
 * when the decoded path is no folder but the text as written is, that is the folder. A plain absolute
 * path is taken as written. */
char *sarc_resource_folder(const char *uri, char **why)
{
    *why = NULL;
    if (uri == NULL) {
        *why = sarc_format("fmuResourceLocation is NULL; FMI 2.0 requires the file: URI of the FMU's resources "
                           "folder (e.g. file:///tmp/Plant/resources)");
        return NULL;
    }
    if (uri[0] == '/') {
        if (sarc_is_dir(uri))
            return strdup(uri);
        *why = sarc_format("fmuResourceLocation '%s' (a plain path, taken as written) %s", uri,
                           access(uri, F_OK) == 0 ? "is not a folder" : "does not exist");
        return NULL;
    }
    if (strncasecmp(uri, "file:", 5) != 0) {
        const char *colon = strchr(uri, ':'), *slash = strchr(uri, '/');
        if (colon != NULL && (slash == NULL || colon < slash) && colon > uri)
            *why = sarc_format("fmuResourceLocation '%s' has the scheme '%.*s': only a local file: URI can name "
                               "the FMU's resources folder", uri, (int)(colon - uri), uri);
        else
            *why = sarc_format("fmuResourceLocation '%s' is a relative path, not a URI: FMI 2.0 requires the "
                               "file: URI of the FMU's resources folder (e.g. file:///tmp/Plant/resources)", uri);
        return NULL;
    }
    const char *path = uri + 5;
    if (path[0] == '/' && path[1] == '/') {
        const char *authority = path + 2, *end = strchr(authority, '/');
        size_t alen = end != NULL ? (size_t)(end - authority) : strlen(authority);
        if (alen != 0 && !(alen == 9 && strncasecmp(authority, "localhost", 9) == 0)) {
            *why = sarc_format("fmuResourceLocation '%s' names the host '%.*s': only local files (file:///path "
                               "or file://localhost/path) can be the FMU's resources", uri, (int)alen, authority);
            return NULL;
        }
        path = authority + alen;
    }
    if (path[0] != '/') {
        *why = sarc_format("fmuResourceLocation '%s' holds no absolute path (a relative file: URI); FMI 2.0 "
                           "requires e.g. file:///tmp/Plant/resources", uri);
        return NULL;
    }
    int bad = 0;
    char *decoded = percent_decoded(path, strcspn(path, "?#"), &bad);
    if (decoded == NULL && !bad)
        return NULL;
    if (decoded != NULL && sarc_is_dir(decoded))
        return decoded;
    if (sarc_is_dir(path)) {
        free(decoded);
        return strdup(path);
    }
    *why = sarc_format("fmuResourceLocation '%s' names the folder %s, which %s", uri,
                       bad ? "(invalid percent-encoding)" : decoded,
                       bad ? "cannot be decoded (RFC 3986: '%' must start %XX, and %00 is no file name)"
                       : access(decoded, F_OK) == 0 ? "is not a folder" : "does not exist");
    free(decoded);
    return NULL;
}
