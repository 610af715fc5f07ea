/* The pointer table of one native FMU library (handles.h). */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "handles.h"

#include <stdint.h>

#define N_BUCKETS 256 /* a power of two; entries chain per bucket */

static HandleNode *buckets[N_BUCKETS];
static size_t counts[3];
static int lock_word;

#if defined(__GNUC__) || defined(__clang__)
static void lock(void)
{
    while (__atomic_test_and_set(&lock_word, __ATOMIC_ACQUIRE)) {
    }
}
static void unlock(void) { __atomic_clear(&lock_word, __ATOMIC_RELEASE); }
#else
static void lock(void) { (void)lock_word; }
static void unlock(void) {}
#endif

/* the bucket of an address: its bits above the allocator's alignment, mixed */
static size_t bucket_of(const void *p)
{
    uint64_t x = (uint64_t)(uintptr_t)p;
    x ^= x >> 4;
    x *= 0x9e3779b97f4a7c15ull;
    return (size_t)(x >> 56) & (N_BUCKETS - 1);
}

void handle_add(HandleNode *node, HandleKind kind)
{
    size_t b = bucket_of(node);
    node->kind = (int)kind;
    lock();
    node->next = buckets[b];
    buckets[b] = node;
    counts[kind]++;
    unlock();
}

/* the link that points at p's entry of that kind, or NULL; called locked.  Only
   entries (our live memory) are read, never p. */
static HandleNode **find(const void *p, HandleKind kind)
{
    HandleNode **link = &buckets[bucket_of(p)];
    for (; *link != NULL; link = &(*link)->next)
        if ((const void *)*link == p) return (*link)->kind == (int)kind ? link : NULL;
    return NULL;
}

int handle_remove(const void *p, HandleKind kind)
{
    HandleNode **link;
    int found = 0;
    if (p == NULL) return 0;
    lock();
    link = find(p, kind);
    if (link != NULL) {
        HandleNode *node = *link;
        *link = node->next;
        node->next = NULL;
        node->kind = 0;
        counts[kind]--;
        found = 1;
    }
    unlock();
    return found;
}

int handle_known(const void *p, HandleKind kind)
{
    int found;
    if (p == NULL) return 0;
    lock();
    found = find(p, kind) != NULL;
    unlock();
    return found;
}

size_t handle_count(HandleKind kind)
{
    size_t n;
    lock();
    n = counts[kind];
    unlock();
    return n;
}
