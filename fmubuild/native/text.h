/*
 * The launcher's pure C pieces: formatted strings, UTF-8 checks, the resource URI, file paths and the
 * files of an FMU's resources folder.
 * Every string they return is allocated (malloc) and belongs to the caller; nothing is cut to a buffer.
 * They touch no Python and no FMI state, so tests/native/text_test.c tests them on their own.
 */
#ifndef SARC_TEXT_H
#define SARC_TEXT_H

#include <stddef.h>

/* printf into a fresh string; NULL only when memory runs out */
char *sarc_format(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* Offset of the first byte that is not part of well-formed UTF-8 (RFC 3629: no overlong form, no
 * surrogate, nothing above U+10FFFF), or -1 when s is valid. */
long sarc_utf8_error(const char *s);

/* 1 when p names a folder */
int sarc_is_dir(const char *p);

/* folder + "/" + file */
char *sarc_join(const char *folder, const char *file);

/* The first line of folder/file without its line end; NULL when the file is unreadable or the line empty. */
char *sarc_read_line(const char *folder, const char *file);

/* The folder fmuResourceLocation names. NULL and, in *why, the reason (an allocated message) when it names
 * none, or when memory runs out (*why then NULL). */
char *sarc_resource_folder(const char *uri, char **why);

/* What the slave is made from, in an FMU's resources folder: *script, the module slavemodule.txt names
 * (folder/<script>.py must be readable), and the first lines of guid_file and launch_file (written by the
 * build). 0 and *why (an allocated message, left NULL when memory ran out) when the folder is not an FMU's; the
 * strings found so far are the caller's to free either way. */
int sarc_read_resources(const char *folder, const char *guid_file, const char *launch_file, char **script,
                        char **guid, char **launch, char **why);

/* text with every '%' doubled: a printf format that prints text exactly; NULL when memory runs out */
char *sarc_escape_percent(const char *text);

/* The directory part of path (everything before the last '/'), or NULL when it has no '/'. */
char *sarc_dirname(const char *path);

/* The file name of path without its directory and without the ending suffix (when it ends so). */
char *sarc_stem(const char *path, const char *suffix);

#endif
