/* Included first by every C file of a native FMU: whatever compiler and flags an
 * importer builds the files of <SourceFiles> with, the library exports the fmi2*
 * functions only (declared with FMI2_EXPORT in fmi2.h, which overrides this).
 *
 * With GCC, Clang and the compilers that follow them (ELF and Mach-O), every other
 * function and table of the file is given hidden visibility: two FMUs loaded into
 * one process with RTLD_GLOBAL cannot bind each other's internals (the glue's
 * MODEL_GUID, the model's functions).  A Windows DLL exports only what is marked
 * __declspec(dllexport), so nothing is needed there.
 *
 * The C library's headers come first: a library function declared while the
 * pragma is in force would be taken for a hidden function of this library and the
 * link would fail (every system header a source file needs is listed here).
 * A file that includes a source file textually (a test) can say
 * "#pragma GCC visibility pop" after it; a test that calls a file's internals through its
 * own shared library builds it with -DNANOPOS_EXPORT_ALL.
 */
#ifndef NANOPOS_FMU_VISIBILITY_H
#define NANOPOS_FMU_VISIBILITY_H

/* mingw-w64: its own C99 printf family (%zu, as the glue's messages use), not msvcrt's */
#if defined(__MINGW32__) && !defined(__USE_MINGW_ANSI_STDIO)
#define __USE_MINGW_ANSI_STDIO 1
#endif

#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#endif

/* outside the include guard: every file that includes this one gets the pragma */
#if (defined(__GNUC__) || defined(__clang__)) && !defined(_WIN32) && !defined(__CYGWIN__) && \
    !defined(NANOPOS_EXPORT_ALL)
#pragma GCC visibility push(hidden)
#endif
