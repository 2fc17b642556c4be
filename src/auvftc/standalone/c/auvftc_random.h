/* auvftc's random streams (docs/spec.md §1, "Random streams"): the generator the Python
 * units and the standalone FMUs share, so that both draw the same numbers.
 *
 *   - seeding: numpy's SeedSequence (entropy words, spawn key) -> generate_state;
 *   - bits: PCG64 (128-bit LCG, XSL-RR output), seeded from 4 SeedSequence words as
 *     numpy.random.PCG64(seed_sequence) is: next_uint64 equals PCG64.random_raw();
 *   - uniform: next_double = (next_uint64 >> 11) * 2^-53 (numpy's Generator.random());
 *   - normal: the 256-layer ziggurat in numpy's layout, with auvftc's own tables
 *     (auvftc_ziggurat.h, computed in high precision from r): draws agree with numpy's
 *     standard_normal to a few units in the last place and consume the same bits.
 *
 * A stream is a plain struct (no pointers): copying it copies the stream's position.
 */
#ifndef AUVFTC_RANDOM_H
#define AUVFTC_RANDOM_H

#include <stddef.h>
#include <stdint.h>

typedef struct {
    uint64_t state_hi, state_lo;   /* the 128-bit LCG state */
    uint64_t inc_hi, inc_lo;       /* the 128-bit increment (odd) */
} auvftc_rng;

/* numpy.random.SeedSequence(entropy, spawn_key).generate_state(n_words, uint32):
 * entropy: n_entropy 32-bit words (an integer seed s < 2^32 is the one word s; a larger
 * one its little-endian 32-bit words; a list [a, b] the words of a then of b, as numpy
 * coerces them); spawn_key: n_spawn words (a child of spawn() has the parent's key plus
 * its index). Writes n_words words to out. */
void auvftc_seed_sequence(const uint32_t *entropy, size_t n_entropy,
                          const uint32_t *spawn_key, size_t n_spawn,
                          uint32_t *out, size_t n_words);

/* the stream of numpy.random.PCG64(SeedSequence(entropy, spawn_key)) */
void auvftc_rng_seed(auvftc_rng *rng, const uint32_t *entropy, size_t n_entropy,
                     const uint32_t *spawn_key, size_t n_spawn);

uint64_t auvftc_rng_next_uint64(auvftc_rng *rng);
/* uniform on [0, 1), 53 bits */
double auvftc_rng_next_double(auvftc_rng *rng);
/* one standard normal draw (ziggurat) */
double auvftc_rng_normal(auvftc_rng *rng);

/* The little-endian 32-bit words numpy's SeedSequence makes of the integer seed (for
 * entropy or a spawn key): writes words[0..1], returns their count (1 if seed < 2^32,
 * else 2). A list of seeds [a, b] is the words of a followed by those of b. */
size_t auvftc_seed_words(uint64_t seed, uint32_t words[2]);

/* The stream of PCG64 from its four 64-bit seed words (what numpy.random.PCG64 takes
 * from seed_seq.generate_state(4, uint64): initstate = (seed[0] << 64) | seed[1],
 * initseq = (seed[2] << 64) | seed[3]); auvftc_rng_seed calls it. */
void auvftc_rng_seed_state(auvftc_rng *rng, const uint64_t seed[4]);

/* n consecutive draws of auvftc_rng_next_uint64 / _next_double / _normal into out */
void auvftc_rng_fill_uint64(auvftc_rng *rng, uint64_t *out, size_t n);
void auvftc_rng_fill_double(auvftc_rng *rng, double *out, size_t n);
void auvftc_rng_fill_normal(auvftc_rng *rng, double *out, size_t n);

#endif
