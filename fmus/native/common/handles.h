/* The table of the pointers one native FMU library handed out: its instances and
 * its FMU states, not yet freed.
 *
 * Every FMI function asks the table first and refuses any other pointer (an
 * instance or a state of another FMU, one already freed, a foreign block, a
 * pointer into the middle of one of ours) without reading the memory it names:
 * a lookup compares the pointer's value with the addresses of the live entries,
 * whose memory is ours.
 *
 * The entry is intrusive: a HandleNode is the first member of the object it
 * registers (the Instance struct, the header of an FMU state), so the table
 * allocates nothing; its only storage is a fixed array of bucket heads, one
 * per library (the library is one FMU model), static by necessity: a foreign
 * pointer comes with no instance to hold a table.
 *
 * Threads: every operation takes a spin lock (GCC/Clang __atomic builtins), so
 * instances may be created, used and freed from different threads at once.
 * The FMI 2.0 rule stays: the calls for one instance, and the calls that use
 * or free one FMU state, come from one thread at a time (a pointer known at
 * the lookup may be freed by another thread right after it).  Without those
 * builtins (another compiler) the lock is a no-op and the importer must call
 * the library from one thread at a time.
 */
#ifndef NANOPOS_HANDLES_H
#define NANOPOS_HANDLES_H

#include <stddef.h>

/* hidden even when the sources are compiled without -fvisibility=hidden: two
   libraries loaded RTLD_GLOBAL must not bind to one table */
#if defined(__GNUC__) && !defined(_WIN32)
#define HANDLE_API __attribute__((visibility("hidden")))
#else
#define HANDLE_API
#endif

typedef enum { HANDLE_INSTANCE = 1, HANDLE_STATE = 2 } HandleKind;

typedef struct HandleNode {
    struct HandleNode *next; /* the next entry of the same bucket */
    int kind;                /* HandleKind; 0 once taken out */
} HandleNode;

/* enter node (the first member of a live object of this library) as kind */
HANDLE_API void handle_add(HandleNode *node, HandleKind kind);

/* take p out of the table; 1 if it was a live entry of that kind, else 0 (nothing
   changed, nothing read at p) */
HANDLE_API int handle_remove(const void *p, HandleKind kind);

/* 1 if p is a live entry of that kind, else 0 (nothing read at p) */
HANDLE_API int handle_known(const void *p, HandleKind kind);

/* the number of live entries of that kind (diagnostics) */
HANDLE_API size_t handle_count(HandleKind kind);

#endif
