/* White Gaussian sensor noise that reproduces numpy's
 * np.random.default_rng(seed).standard_normal() draw for draw, so that a native
 * FMU with noise agrees with its Python twin (which uses that generator).
 *
 * Three layers, as numpy has them (numpy >= 1.17, Generator with PCG64):
 *  - seeding: SeedSequence(seed) -- the seed's 32-bit words hashed into a pool
 *    of four words, from which generate_state(4, uint64) gives the 128-bit PCG
 *    state seed and stream increment;
 *  - PCG64 (XSL-RR 128/64): state = state * M + inc (mod 2^128), output
 *    rotr64(hi ^ lo, hi >> 58); doubles are (next64 >> 11) * 2^-53;
 *  - standard normals by a 256-layer ziggurat (Marsaglia & Tsang) on 52-bit
 *    integers, with the tail r = 3.6541528853610088 sampled by Marsaglia's
 *    exponential method.  The layer tables are computed here at seeding from
 *    the ziggurat's defining constants (r and the layer area v).
 *
 * C99, no 128-bit integer type (64-bit halves), no allocation, no globals:
 * the whole generator, tables included, is plain data (FMU state = byte copy).
 */
#ifndef NANOPOS_NOISE_H
#define NANOPOS_NOISE_H

#include <stdint.h>

typedef struct { uint64_t hi, lo; } NzU128;

/* the generator's state: 32 bytes, copied per step by callers that may discard */
typedef struct { NzU128 state, inc; } NoisePcg;

/* the ziggurat's layer tables (constants, computed once by noise_tables) */
typedef struct {
    uint64_t ki[256];   /* layer acceptance bounds on the 52-bit integer */
    double wi[256];     /* layer widths / 2^52 */
    double fi[256];     /* exp(-x_i^2 / 2) at the layer edges */
} NoiseTables;

/* seed as numpy's default_rng(seed) for an integer seed >= 0 */
void noise_seed(NoisePcg *g, uint64_t seed);
void noise_tables(NoiseTables *t);
uint64_t noise_next64(NoisePcg *g);                        /* bit_generator.random_raw() */
double noise_next_double(NoisePcg *g);                     /* Generator.random() */
double noise_normal(NoisePcg *g, const NoiseTables *t);    /* Generator.standard_normal() */

#endif
