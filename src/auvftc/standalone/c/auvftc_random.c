/* auvftc's random streams (auvftc_random.h; docs/spec.md §1, "Random streams").
 *
 * Bit for bit the same numbers as the Python streams (auvftc.model.random): numpy's
 * SeedSequence and PCG64, numpy's uniform, and the ziggurat of numpy's layout with
 * auvftc's own tables (auvftc_ziggurat.h). Portable C11: the 128-bit arithmetic of PCG64
 * is done on two uint64 halves (no __int128), only libm's exp and log1p are used.
 *
 * Floating point must be IEEE double with no extended intermediate precision and no
 * contraction of a*b+c into a fused multiply-add (the Python side rounds every
 * operation): gcc -std=c11 does not contract; clang and MSVC are told so below.
 */
#include "auvftc_random.h"
#include "auvftc_ziggurat.h"

#include <float.h>
#include <math.h>

#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(_MSC_VER)
#pragma fp_contract(off)
#endif

#if defined(FLT_EVAL_METHOD) && FLT_EVAL_METHOD > 0
#error "auvftc_random.c needs double arithmetic without extended precision (FLT_EVAL_METHOD 0), e.g. SSE2 on x86"
#endif

/* -- SeedSequence (numpy.random.bit_generator) ------------------------------------- */

#define SS_POOL_SIZE 4
#define SS_INIT_A UINT32_C(0x43b0d7e5)
#define SS_MULT_A UINT32_C(0x931e8875)
#define SS_INIT_B UINT32_C(0x8b51f9dd)
#define SS_MULT_B UINT32_C(0x58f38ded)
#define SS_MIX_MULT_L UINT32_C(0xca01f9dd)
#define SS_MIX_MULT_R UINT32_C(0x4973f715)
#define SS_XSHIFT 16

static uint32_t ss_hashmix(uint32_t value, uint32_t *hash_const)
{
    value ^= *hash_const;
    *hash_const *= SS_MULT_A;
    value *= *hash_const;
    value ^= value >> SS_XSHIFT;
    return value;
}

static uint32_t ss_mix(uint32_t x, uint32_t y)
{
    uint32_t result = SS_MIX_MULT_L * x - SS_MIX_MULT_R * y;
    result ^= result >> SS_XSHIFT;
    return result;
}

/* The assembled entropy of numpy's SeedSequence: the entropy words, padded with zeros to
 * the pool size if there is a spawn key (numpy >= 1.19), then the spawn key. */
typedef struct {
    const uint32_t *entropy;
    size_t n_entropy, n_run;
    const uint32_t *spawn_key;
    size_t n_spawn;
} ss_words;

static size_t ss_len(const ss_words *w) { return w->n_run + w->n_spawn; }

static uint32_t ss_word(const ss_words *w, size_t k)
{
    if (k < w->n_run)
        return k < w->n_entropy ? w->entropy[k] : 0u;
    return w->spawn_key[k - w->n_run];
}

void auvftc_seed_sequence(const uint32_t *entropy, size_t n_entropy,
                          const uint32_t *spawn_key, size_t n_spawn,
                          uint32_t *out, size_t n_words)
{
    ss_words w;
    uint32_t pool[SS_POOL_SIZE];
    uint32_t hash_const = SS_INIT_A;
    size_t i, i_src, i_dst, n;

    w.entropy = entropy;
    w.n_entropy = n_entropy;
    w.n_run = (n_spawn > 0 && n_entropy < SS_POOL_SIZE) ? SS_POOL_SIZE : n_entropy;
    w.spawn_key = spawn_key;
    w.n_spawn = n_spawn;
    n = ss_len(&w);

    /* mix_entropy */
    for (i = 0; i < SS_POOL_SIZE; i++)
        pool[i] = ss_hashmix(i < n ? ss_word(&w, i) : 0u, &hash_const);
    for (i_src = 0; i_src < SS_POOL_SIZE; i_src++)
        for (i_dst = 0; i_dst < SS_POOL_SIZE; i_dst++)
            if (i_src != i_dst)
                pool[i_dst] = ss_mix(pool[i_dst], ss_hashmix(pool[i_src], &hash_const));
    for (i_src = SS_POOL_SIZE; i_src < n; i_src++)
        for (i_dst = 0; i_dst < SS_POOL_SIZE; i_dst++)
            pool[i_dst] = ss_mix(pool[i_dst], ss_hashmix(ss_word(&w, i_src), &hash_const));

    /* generate_state */
    hash_const = SS_INIT_B;
    for (i = 0; i < n_words; i++) {
        uint32_t v = pool[i % SS_POOL_SIZE];
        v ^= hash_const;
        hash_const *= SS_MULT_B;
        v *= hash_const;
        v ^= v >> SS_XSHIFT;
        out[i] = v;
    }
}

size_t auvftc_seed_words(uint64_t seed, uint32_t words[2])
{
    words[0] = (uint32_t)(seed & UINT32_C(0xffffffff));
    words[1] = (uint32_t)(seed >> 32);
    return words[1] ? 2u : 1u;
}

/* -- PCG64 (numpy.random.PCG64: pcg_setseq_128_xsl_rr_64) ------------------------------ */

#define PCG_MULT_HI UINT64_C(0x2360ED051FC65DA4)
#define PCG_MULT_LO UINT64_C(0x4385DF649FCCF645)

/* the full 128-bit product of two 64-bit words */
static void mul_64x64(uint64_t a, uint64_t b, uint64_t *hi, uint64_t *lo)
{
    const uint64_t m32 = UINT64_C(0xffffffff);
    uint64_t a0 = a & m32, a1 = a >> 32, b0 = b & m32, b1 = b >> 32;
    uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
    uint64_t mid = (p00 >> 32) + (p01 & m32) + (p10 & m32);
    *lo = (p00 & m32) | (mid << 32);
    *hi = p11 + (p01 >> 32) + (p10 >> 32) + (mid >> 32);
}

/* state = state * MULT + inc (mod 2^128) */
static void pcg_step(auvftc_rng *rng)
{
    uint64_t hi, lo, sum;
    mul_64x64(rng->state_lo, PCG_MULT_LO, &hi, &lo);
    hi += rng->state_hi * PCG_MULT_LO + rng->state_lo * PCG_MULT_HI;
    sum = lo + rng->inc_lo;
    hi += rng->inc_hi + (sum < lo ? 1u : 0u);
    rng->state_hi = hi;
    rng->state_lo = sum;
}

/* state += (hi, lo) (mod 2^128) */
static void pcg_add(auvftc_rng *rng, uint64_t hi, uint64_t lo)
{
    uint64_t sum = rng->state_lo + lo;
    rng->state_hi += hi + (sum < lo ? 1u : 0u);
    rng->state_lo = sum;
}

void auvftc_rng_seed_state(auvftc_rng *rng, const uint64_t seed[4])
{
    /* pcg_setseq_128_srandom_r(initstate = (seed[0], seed[1]), initseq = (seed[2], seed[3])) */
    rng->state_hi = 0;
    rng->state_lo = 0;
    rng->inc_hi = (seed[2] << 1) | (seed[3] >> 63);
    rng->inc_lo = (seed[3] << 1) | 1u;
    pcg_step(rng);
    pcg_add(rng, seed[0], seed[1]);
    pcg_step(rng);
}

void auvftc_rng_seed(auvftc_rng *rng, const uint32_t *entropy, size_t n_entropy,
                     const uint32_t *spawn_key, size_t n_spawn)
{
    uint32_t words[8];
    uint64_t seed[4];
    int k;
    /* generate_state(4, uint64): 8 words, paired little-endian */
    auvftc_seed_sequence(entropy, n_entropy, spawn_key, n_spawn, words, 8);
    for (k = 0; k < 4; k++)
        seed[k] = (uint64_t)words[2 * k] | ((uint64_t)words[2 * k + 1] << 32);
    auvftc_rng_seed_state(rng, seed);
}

uint64_t auvftc_rng_next_uint64(auvftc_rng *rng)
{
    uint64_t v;
    unsigned rot;
    pcg_step(rng);
    v = rng->state_hi ^ rng->state_lo;
    rot = (unsigned)(rng->state_hi >> 58);
    return (v >> rot) | (v << ((64u - rot) & 63u));
}

double auvftc_rng_next_double(auvftc_rng *rng)
{
    return (double)(auvftc_rng_next_uint64(rng) >> 11) * (1.0 / 9007199254740992.0);
}

/* -- the ziggurat ---------------------------------------------------------------------- */

double auvftc_rng_normal(auvftc_rng *rng)
{
    for (;;) {
        uint64_t r = auvftc_rng_next_uint64(rng);
        int idx = (int)(r & 0xff);
        uint64_t rabs;
        int sign;
        double x;
        r >>= 8;
        sign = (int)(r & 0x1);
        rabs = (r >> 1) & UINT64_C(0x000fffffffffffff);
        x = (double)rabs * auvftc_ziggurat_wi[idx];
        if (sign)
            x = -x;
        if (rabs < auvftc_ziggurat_ki[idx])
            return x;
        if (idx == 0) {
            /* the tail beyond r (Marsaglia): 1 - U avoids log(0) */
            for (;;) {
                double xx = -AUVFTC_ZIGGURAT_INV_R * log1p(-auvftc_rng_next_double(rng));
                double yy = -log1p(-auvftc_rng_next_double(rng));
                if (yy + yy > xx * xx)
                    return ((rabs >> 8) & 0x1) ? -(AUVFTC_ZIGGURAT_R + xx)
                                               : AUVFTC_ZIGGURAT_R + xx;
            }
        } else {
            double u = auvftc_rng_next_double(rng);
            double y = (auvftc_ziggurat_fi[idx - 1] - auvftc_ziggurat_fi[idx]) * u;
            y = y + auvftc_ziggurat_fi[idx];
            if (y < exp(-0.5 * x * x))
                return x;
        }
    }
}

void auvftc_rng_fill_uint64(auvftc_rng *rng, uint64_t *out, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++)
        out[i] = auvftc_rng_next_uint64(rng);
}

void auvftc_rng_fill_double(auvftc_rng *rng, double *out, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++)
        out[i] = auvftc_rng_next_double(rng);
}

void auvftc_rng_fill_normal(auvftc_rng *rng, double *out, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++)
        out[i] = auvftc_rng_normal(rng);
}
