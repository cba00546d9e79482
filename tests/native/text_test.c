/*
 * Unit test of the launcher's pure C pieces (fmubuild/native/text.c): UTF-8 checks, the resource URI,
 * paths and lines of any length, the files of a resources folder, messages with '%' in them. Run by tests/launcher/test_launcher.py as `text_test DIR`, DIR an empty scratch
 * folder; prints one line per failed check and exits 1 when any failed.
 */
#include "text.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "check.h"

static void utf8(void)
{
    const struct { const char *s; long at; } cases[] = {
        {"", -1}, {"plain ascii", -1}, {"\xc3\xbc", -1}, {"\xe6\xa8\xa1\xe5\x9e\x8b", -1}, {"\xf0\x9f\x98\x80", -1},
        {"a\xff", 1}, {"\xc0\xaf", 0} /* overlong '/' */, {"\xe0\x80\xaf", 0}, {"\xed\xa0\x80", 0} /* surrogate */,
        {"\xf4\x90\x80\x80", 0} /* above U+10FFFF */, {"ab\xc3", 2} /* cut at the end */, {"\xc3(", 0},
    };
    for (size_t i = 0; i < sizeof cases / sizeof *cases; i++)
        CHECK(sarc_utf8_error(cases[i].s) == cases[i].at, "utf8 case %zu: %ld, expected %ld", i,
              sarc_utf8_error(cases[i].s), cases[i].at);
}

/* folder is the decoded path uri names; expect NULL for a refusal whose reason holds `reason` */
static void uri(const char *u, const char *folder, const char *reason)
{
    char *why = NULL;
    char *got = sarc_resource_folder(u, &why);
    if (folder != NULL)
        CHECK(got != NULL && strcmp(got, folder) == 0, "%.200s -> %.200s (%.300s), expected %.200s", u,
              got ? got : "NULL", why ? why : "", folder);
    else
        CHECK(got == NULL && why != NULL && strstr(why, reason) != NULL, "%.200s -> %.200s, reason %.300s, expected "
              "refusal with '%s'", u, got ? got : "NULL", why ? why : "NULL", reason);
    free(got);
    free(why);
}

static void uris(const char *dir)
{
    char *plain = sarc_format("%s/Plant (1) %%20 \xc3\xbc", dir);
    mkdir(plain, 0700);
    char *encoded = sarc_format("file://%s/Plant%%20%%281%%29%%20%%2520%%20%%C3%%BC", dir);
    char *written = sarc_format("file://%s", plain);
    char *localhost = sarc_format("FILE://LocalHost%s/Plant%%20%%281%%29%%20%%2520%%20%%C3%%BC?x#y", dir);
    uri(encoded, plain, NULL);
    uri(written, plain, NULL);
    uri(localhost, plain, NULL);
    uri(plain, plain, NULL);
    uri(NULL, NULL, "is NULL");
    uri("http://example.com/r", NULL, "has the scheme 'http'");
    uri("resources", NULL, "is a relative path");
    uri("file:resources", NULL, "holds no absolute path");
    uri("file://server/r", NULL, "names the host 'server'");
    uri("file:///tmp/a%zz", NULL, "invalid percent-encoding");
    uri("file:///tmp/a%4", NULL, "invalid percent-encoding");
    uri("file:///tmp/a%00b", NULL, "invalid percent-encoding");
    uri("file:///nonexistent", NULL, "/nonexistent, which does not exist");
    uri("/nonexistent", NULL, "(a plain path, taken as written) does not exist");

    /* a folder of ~3000 bytes is decoded whole; a path beyond the kernel's PATH_MAX is refused naming it
     * whole, never cut to a prefix that may exist */
    char *deep = sarc_format("%s", dir);
    for (int i = 0; i < 24; i++) {
        char *next = sarc_format("%s/%0120d", deep, i);
        free(deep);
        deep = next;
        mkdir(deep, 0700);
    }
    char *deep_uri = sarc_format("file://%s", deep);
    uri(deep_uri, deep, NULL);
    char *missing = sarc_format("file://%s/%05000d", dir, 7);
    char *expect = sarc_format("%s/%05000d, which does not exist", dir, 7);
    uri(missing, NULL, expect);
    free(deep), free(deep_uri), free(missing), free(expect);
    free(plain), free(encoded), free(written), free(localhost);
}

static void paths(const char *dir)
{
    char *j = sarc_join("/a/b", "c.txt");
    CHECK(j && strcmp(j, "/a/b/c.txt") == 0, "join %s", j);
    free(j);
    char *d = sarc_dirname("/a/b/Plant.so");
    CHECK(d && strcmp(d, "/a/b") == 0, "dirname %s", d);
    free(d);
    CHECK(sarc_dirname("Plant.so") == NULL, "dirname of a bare name");
    char *s = sarc_stem("/a/b/Plant.so", ".so");
    CHECK(s && strcmp(s, "Plant") == 0, "stem %s", s);
    free(s);
    s = sarc_stem("/a/b/.so", ".so");
    CHECK(s && strcmp(s, ".so") == 0, "stem of '.so' %s", s);
    free(s);

    /* a first line of 100000 bytes is read whole; CRLF ends it; an empty file or line is none */
    char *file = sarc_join(dir, "line.txt");
    FILE *f = fopen(file, "w");
    for (int i = 0; i < 100000; i++)
        fputc('a' + i % 26, f);
    fputs("\r\nsecond\n", f);
    fclose(f);
    char *line = sarc_read_line(dir, "line.txt");
    CHECK(line && strlen(line) == 100000 && line[99999] == 'a' + 99999 % 26, "long line: %zu bytes",
          line ? strlen(line) : 0);
    free(line);
    f = fopen(file, "w");
    fclose(f);
    CHECK(sarc_read_line(dir, "line.txt") == NULL, "an empty file has no line");
    CHECK(sarc_read_line(dir, "absent.txt") == NULL, "an absent file has no line");
    free(file);
    char *big = sarc_format("%0*d", 70000, 5);
    CHECK(big && strlen(big) == 70000, "format of 70000 bytes");
    free(big);
}

static void write_file(const char *dir, const char *name, const char *text)
{
    char *path = sarc_join(dir, name);
    FILE *f = fopen(path, "w");
    fputs(text, f);
    fclose(f);
    free(path);
}

/* sarc_read_resources on dir as it is: expect success, or a refusal whose reason holds `reason` */
static void resources_case(const char *dir, const char *reason)
{
    char *script, *guid, *launch, *why = NULL;
    int ok = sarc_read_resources(dir, "guid.txt", "launch.txt", &script, &guid, &launch, &why);
    if (reason == NULL)
        CHECK(ok && strcmp(script, "model") == 0 && strcmp(guid, "{1234}") == 0 && strcmp(launch, "pkg.launch") == 0
              && why == NULL, "resources: %d %s %s %s (%s)", ok, script ? script : "NULL", guid ? guid : "NULL",
              launch ? launch : "NULL", why ? why : "");
    else
        CHECK(!ok && why != NULL && strstr(why, reason) != NULL, "resources: %d, reason %.300s, expected '%s'", ok,
              why ? why : "NULL", reason);
    free(script), free(guid), free(launch), free(why);
}

static void resources(const char *scratch)
{
    char *dir = sarc_join(scratch, "resources");
    mkdir(dir, 0700);
    resources_case(dir, "has no slavemodule.txt (it is not this FMU's resources");
    write_file(dir, "slavemodule.txt", "model\n");
    resources_case(dir, "has no readable model.py, the script slavemodule.txt names");
    write_file(dir, "model.py", "");
    resources_case(dir, "has no guid.txt (written by the build)");
    write_file(dir, "guid.txt", "{1234}\r\n");
    resources_case(dir, "has no launch.txt (written by the build)");
    write_file(dir, "launch.txt", "pkg.launch\n");
    resources_case(dir, NULL);
    free(dir);
}

static void percent(void)
{
    const char *cases[][2] = {{"", ""}, {"no percent", "no percent"}, {"%", "%%"}, {"%s and %d%%", "%%s and %%d%%%%"},
                              {"100 %", "100 %%"}};
    for (size_t i = 0; i < sizeof cases / sizeof *cases; i++) {
        char *got = sarc_escape_percent(cases[i][0]);
        CHECK(got != NULL && strcmp(got, cases[i][1]) == 0, "escape '%s' -> '%s', expected '%s'", cases[i][0],
              got ? got : "NULL", cases[i][1]);
        free(got);
    }
    /* the escaped text printed as a format gives the text back: what a printf-style logger does with it */
    char *escaped = sarc_escape_percent("50 %s of %d");
    char printed[64];
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wformat-nonliteral"
    snprintf(printed, sizeof printed, escaped, 0);
#pragma GCC diagnostic pop
    CHECK(strcmp(printed, "50 %s of %d") == 0, "printed '%s'", printed);
    free(escaped);
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: text_test EMPTY_DIR\n");
        return 2;
    }
    utf8();
    uris(argv[1]);
    paths(argv[1]);
    resources(argv[1]);
    percent();
    printf("%d failures\n", failures);
    return failures != 0;
}
