/* The C unit tests' one assertion: a failed CHECK prints where and why and counts; main returns the count. */
#ifndef SARC_TEST_CHECK_H
#define SARC_TEST_CHECK_H

#include <stdio.h>

static int failures;

#define CHECK(cond, ...)                                                                            \
    do {                                                                                            \
        if (!(cond)) {                                                                              \
            failures++;                                                                             \
            printf("FAIL %s:%d: ", __FILE__, __LINE__);                                             \
            printf(__VA_ARGS__);                                                                    \
            putchar('\n');                                                                          \
        }                                                                                           \
    } while (0)

#endif
