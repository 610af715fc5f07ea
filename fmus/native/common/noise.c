/* numpy-compatible Gaussian noise: see noise.h. */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "detmath.h" /* exp, log, pow, sin, ...: the same bits on every platform */
#include "noise.h"

#include <math.h>
#include <string.h>

/* ---- SeedSequence ------------------------------------------------------- */
#define SS_INIT_A 0x43b0d7e5u
#define SS_MULT_A 0x931e8875u
#define SS_INIT_B 0x8b51f9ddu
#define SS_MULT_B 0x58f38dedu
#define SS_MIX_L 0xca01f9ddu
#define SS_MIX_R 0x4973f715u
#define SS_POOL 4

static uint32_t ss_hashmix(uint32_t value, uint32_t *hc)
{
    value ^= *hc;
    *hc *= SS_MULT_A;
    value *= *hc;
    value ^= value >> 16;
    return value;
}

static uint32_t ss_mix(uint32_t x, uint32_t y)
{
    uint32_t r = SS_MIX_L * x - SS_MIX_R * y;
    r ^= r >> 16;
    return r;
}

/* ---- 128-bit arithmetic in 64-bit halves ---------------------------------- */
static void mul64(uint64_t a, uint64_t b, uint64_t *hi, uint64_t *lo)
{
    uint64_t a0 = a & 0xffffffffu, a1 = a >> 32, b0 = b & 0xffffffffu, b1 = b >> 32;
    uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
    uint64_t mid = (p00 >> 32) + (p01 & 0xffffffffu) + (p10 & 0xffffffffu);
    *lo = (mid << 32) | (p00 & 0xffffffffu);
    *hi = p11 + (p01 >> 32) + (p10 >> 32) + (mid >> 32);
}

static NzU128 add128(NzU128 a, NzU128 b)
{
    NzU128 r;
    r.lo = a.lo + b.lo;
    r.hi = a.hi + b.hi + (r.lo < a.lo);
    return r;
}

static NzU128 mul128(NzU128 a, NzU128 b)
{
    NzU128 r;
    mul64(a.lo, b.lo, &r.hi, &r.lo);
    r.hi += a.hi * b.lo + a.lo * b.hi;
    return r;
}

static const NzU128 PCG_MULT = {0x2360ED051FC65DA4ull, 0x4385DF649FCCF645ull};

static void pcg_step(NoisePcg *g)
{
    g->state = add128(mul128(g->state, PCG_MULT), g->inc);
}

uint64_t noise_next64(NoisePcg *g)
{
    uint64_t x;
    unsigned rot;
    pcg_step(g);
    x = g->state.hi ^ g->state.lo;
    rot = (unsigned)(g->state.hi >> 58);
    return (x >> rot) | (x << ((64u - rot) & 63u));
}

double noise_next_double(NoisePcg *g)
{
    return (double)(noise_next64(g) >> 11) * (1.0 / 9007199254740992.0);
}

/* ---- ziggurat tables -------------------------------------------------------- */
#define ZIG_R 3.6541528853610088       /* start of the tail */
#define ZIG_M 4503599627370496.0       /* 2^52 */

/* exp(-x^2/2) in double-double */
static DetDD zig_f(DetDD x)
{
    DetDD h = det_dd_mul(x, x);
    h.hi *= -0.5;
    h.lo *= -0.5;
    return det_dd_exp(h);
}

/* floor(x * 2^52) of a double-double x in [0, 1) (the long double code truncated so) */
static uint64_t zig_k(DetDD x)
{
    double hi = x.hi * ZIG_M, lo = x.lo * ZIG_M, k = floor(hi);
    if (k == hi && lo < 0.0)
        k -= 1.0;
    return (uint64_t)k;
}

void noise_tables(NoiseTables *g)
{
    /* the layer edges x_i from the tail start r down, every layer of area
     * v = r f(r) + int_r^inf f (f(x) = exp(-x^2/2)):
     *   x_{i-1} = sqrt(-2 ln(v / x_i + f(x_i))),
     * computed in double-double (detmath.h: the same bits on every platform, no long
     * double) and rounded once */
    const DetDD v = det_ziggurat_area();
    DetDD dn = det_dd(ZIG_R), tn = dn, q = det_dd_div(v, zig_f(dn));
    int i;
    g->ki[0] = zig_k(det_dd_div(dn, q));
    g->ki[1] = 0;
    g->wi[0] = q.hi / ZIG_M;
    g->wi[255] = dn.hi / ZIG_M;
    g->fi[0] = 1.0;
    g->fi[255] = zig_f(dn).hi;
    for (i = 254; i >= 1; i--) {
        DetDD a = det_dd_log(det_dd_add(det_dd_div(v, dn), zig_f(dn)));
        a.hi *= -2.0;
        a.lo *= -2.0;
        dn = det_dd_sqrt(a);
        g->ki[i + 1] = zig_k(det_dd_div(dn, tn));
        tn = dn;
        g->fi[i] = zig_f(dn).hi;
        g->wi[i] = dn.hi / ZIG_M;
    }
}

void noise_seed(NoisePcg *g, uint64_t seed)
{
    uint32_t ent[2], pool[SS_POOL], words[8], hc;
    int n_ent = 0, i, j;
    uint64_t v[4];
    NzU128 s, inc;
    /* the seed's 32-bit words, least significant first (0 is one word) */
    ent[n_ent++] = (uint32_t)(seed & 0xffffffffu);
    if (seed >> 32)
        ent[n_ent++] = (uint32_t)(seed >> 32);
    hc = SS_INIT_A;
    for (i = 0; i < SS_POOL; i++)
        pool[i] = ss_hashmix(i < n_ent ? ent[i] : 0u, &hc);
    for (i = 0; i < SS_POOL; i++)
        for (j = 0; j < SS_POOL; j++)
            if (i != j)
                pool[j] = ss_mix(pool[j], ss_hashmix(pool[i], &hc));
    for (i = SS_POOL; i < n_ent; i++)
        for (j = 0; j < SS_POOL; j++)
            pool[j] = ss_mix(pool[j], ss_hashmix(ent[i], &hc));
    /* generate_state(4, uint64): 8 words from the pool, pairs little-endian */
    hc = SS_INIT_B;
    for (i = 0; i < 8; i++) {
        uint32_t d = pool[i % SS_POOL];
        d ^= hc;
        hc *= SS_MULT_B;
        d *= hc;
        d ^= d >> 16;
        words[i] = d;
    }
    for (i = 0; i < 4; i++)
        v[i] = (uint64_t)words[2 * i] | ((uint64_t)words[2 * i + 1] << 32);
    /* pcg64_set_seed: initstate = v0:v1, initseq = v2:v3 (high word first) */
    s.hi = v[0];
    s.lo = v[1];
    inc.hi = (v[2] << 1) | (v[3] >> 63);
    inc.lo = (v[3] << 1) | 1u;
    g->state.hi = g->state.lo = 0;
    g->inc = inc;
    pcg_step(g);
    g->state = add128(g->state, s);
    pcg_step(g);
}

double noise_normal(NoisePcg *g, const NoiseTables *t)
{
    for (;;) {
        uint64_t r = noise_next64(g);
        int idx = (int)(r & 0xff);
        uint64_t rabs;
        int sign;
        double x;
        r >>= 8;
        sign = (int)(r & 0x1);
        rabs = (r >> 1) & 0x000fffffffffffffull;
        x = (double)rabs * t->wi[idx];
        if (sign)
            x = -x;
        if (rabs < t->ki[idx])
            return x; /* inside the layer's rectangle */
        if (idx == 0) {
            /* the tail beyond r */
            for (;;) {
                double xx = -(1.0 / ZIG_R) * det_log1p(-noise_next_double(g));
                double yy = -det_log1p(-noise_next_double(g));
                if (yy + yy > xx * xx)
                    return ((rabs >> 8) & 0x1) ? -(ZIG_R + xx) : ZIG_R + xx;
            }
        } else if ((t->fi[idx - 1] - t->fi[idx]) * noise_next_double(g) + t->fi[idx] < det_exp(-0.5 * x * x)) {
            return x;
        }
    }
}
