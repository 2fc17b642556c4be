"""auvftc's random streams (SPEC §1, "Random streams"): the generator the Python units
and the standalone C FMUs share, so that both draw exactly the same numbers.

numpy's ``Generator.standard_normal`` uses ziggurat tables that are internal to numpy and
cannot be reproduced bit for bit elsewhere, so the project defines its own generator,
identical here and in ``standalone/c/auvftc_random.c``:

- seeding: numpy's :class:`numpy.random.SeedSequence` (entropy words and spawn key ->
  ``generate_state``), implemented in C as well;
- bits: PCG64 (numpy's: 128-bit LCG, XSL-RR output), seeded from
  ``seed_seq.generate_state(4, np.uint64)`` as :class:`numpy.random.PCG64` is; here it is
  numpy's own bit generator, whose ``random_raw()`` the C code equals bit for bit;
- uniform: ``(next_uint64 >> 11) * 2**-53``, which is numpy's ``Generator.random()``;
- normal: the 256-layer Marsaglia–Tsang ziggurat in numpy's layout (low 8 bits the
  layer, the next bit the sign, the next 52 bits the abscissa; fast accept if
  ``rabs < ki[idx]``; layer 0 -> the tail beyond r with two uniforms and ``log1p``; else
  the wedge test with ``fi`` and ``exp(-x*x/2)``) with auvftc's own tables
  (:func:`ziggurat_tables`), computed here in 60-digit decimal arithmetic from
  :data:`ZIGGURAT_R`. The committed C header ``auvftc_ziggurat.h`` is written by
  :func:`ziggurat_header` from the same numbers (a test checks that it is up to date).
  A draw consumes the same bits as numpy's ``standard_normal`` (except where a table
  entry's rounding changes an accept decision: not once in 4e6 measured draws) and
  equals it to 2 units in the last place (median; at most 5 ULP in layers 100-255, up to
  150 ULP = 1.7e-14 relative in layer 1, where numpy's double-precision tables are
  least accurate).

Every libm call whose result feeds a draw goes through :mod:`math` (``math.exp``,
``math.log1p``: the platform's libm, as the C code uses), never through numpy's
vectorised ufuncs, which may differ from libm in the last bit. The vectorised fast path
(layer look-up and one multiplication, exact in IEEE arithmetic) is numpy; the rare
rejections run per draw in Python.
"""

from __future__ import annotations

import decimal
import functools
import math
from pathlib import Path

import numpy as np

__all__ = ["ZIGGURAT_R", "Stream", "stream", "spawn_streams", "ziggurat_tables",
           "ziggurat_header", "write_ziggurat_header", "ZIGGURAT_HEADER"]

#: the rightmost layer's abscissa of the 256-layer normal ziggurat (numpy's value); the
#: tables are computed from this double (its exact binary value)
ZIGGURAT_R = 3.6541528853610088
#: digits of the decimal arithmetic the tables are computed in
_DIGITS = 60
#: the committed C header the tables are written into
ZIGGURAT_HEADER = Path(__file__).resolve().parent.parent / "standalone" / "c" / "auvftc_ziggurat.h"

_MASK52 = (1 << 52) - 1
_TWO_M53 = 1.0 / 9007199254740992.0          # 2**-53


# -- the tables -----------------------------------------------------------------------

def _pi(ctx: decimal.Context) -> decimal.Decimal:
    """pi to the context's precision (the series of the decimal module's documentation)."""
    with decimal.localcontext(ctx) as c:
        c.prec += 4
        three = decimal.Decimal(3)
        lasts, t, s, n, na, d, da = 0, three, 3, 1, 0, 0, 24
        while s != lasts:
            lasts = s
            n, na = n + na, na + 8
            d, da = d + da, da + 32
            t = (t * n) / d
            s += t
    return +s


def _erfc(z: decimal.Decimal, ctx: decimal.Context) -> decimal.Decimal:
    """erfc(z) = 1 - erf(z) for z > 0 of moderate size, with
    erf(z) = 2/sqrt(pi) exp(-z^2) sum_n 2^n z^(2n+1) / (1 3 5 ... (2n+1)) (positive terms;
    the cancellation in 1 - erf costs a few digits, covered by 30 guard digits)."""
    with decimal.localcontext(ctx) as c:
        c.prec += 30
        z2 = z * z
        term = z
        total = term
        n = 0
        eps = decimal.Decimal(10) ** (-(c.prec + 5))
        while term > eps * total:
            n += 1
            term = term * 2 * z2 / (2 * n + 1)
            total += term
        erf = 2 / _pi(c).sqrt() * (-z2).exp() * total
        out = 1 - erf
    return +out


@functools.cache
def ziggurat_tables() -> tuple[tuple[int, ...], tuple[float, ...], tuple[float, ...], float]:
    """(ki, wi, fi, inv_r): the 256-layer ziggurat tables in numpy's layout, computed in
    60-digit decimal arithmetic from r = :data:`ZIGGURAT_R`, f(x) = exp(-x^2/2):

    - v = r f(r) + sqrt(pi/2) erfc(r/sqrt 2) (the area of each layer);
    - x_255 = r, x_i = sqrt(-2 ln(v/x_{i+1} + f(x_{i+1}))) for i = 254 ... 1;
    - ki[0] = floor(2^52 r f(r)/v), ki[1] = 0, ki[i] = floor(2^52 x_{i-1}/x_i);
    - wi[0] = v/f(r)/2^52, wi[i] = x_i/2^52;
    - fi[0] = 1, fi[i] = f(x_i);
    - inv_r = 1/r;

    each double correctly rounded from its decimal value."""
    ctx = decimal.Context(prec=_DIGITS)
    D = decimal.Decimal
    with decimal.localcontext(ctx):
        r = D(ZIGGURAT_R)                         # exact binary value of the double
        m = D(2) ** 52

        def f(x):
            return (-(x * x) / 2).exp()

        v = r * f(r) + (_pi(ctx) / 2).sqrt() * _erfc(r / D(2).sqrt(), ctx)
        x = [D(0)] * 256
        x[255] = r
        for i in range(254, 0, -1):
            x[i] = (-2 * (v / x[i + 1] + f(x[i + 1])).ln()).sqrt()
        ki = [int((m * r * f(r) / v).to_integral_value(decimal.ROUND_FLOOR)), 0]
        ki += [int((m * x[i - 1] / x[i]).to_integral_value(decimal.ROUND_FLOOR))
               for i in range(2, 256)]
        wi = [float(v / f(r) / m)] + [float(x[i] / m) for i in range(1, 256)]
        fi = [1.0] + [float(f(x[i])) for i in range(1, 256)]
        inv_r = float(1 / r)
    return tuple(ki), tuple(wi), tuple(fi), inv_r


def ziggurat_header() -> str:
    """The text of ``auvftc_ziggurat.h`` (:data:`ZIGGURAT_HEADER`): the tables of
    :func:`ziggurat_tables` as C arrays, doubles as exact hexadecimal literals."""
    ki, wi, fi, inv_r = ziggurat_tables()
    lines = [
        "/* auvftc's 256-layer normal ziggurat tables (docs/spec.md §1, \"Random streams\").",
        " *",
        " * GENERATED by auvftc.model.random.write_ziggurat_header() -- do not edit; the",
        " * Python streams compute the same numbers (auvftc.model.random.ziggurat_tables) and",
        " * a test checks that this file equals a regeneration.",
        " *",
        f" * Computed in {_DIGITS}-digit decimal arithmetic from r = {ZIGGURAT_R:.17g} (the exact",
        f" * value of the double {ZIGGURAT_R.hex()}), f(x) = exp(-x^2/2),",
        " * v = r f(r) + sqrt(pi/2) erfc(r/sqrt 2),",
        " * x_255 = r, x_i = sqrt(-2 ln(v/x_{i+1} + f(x_{i+1}))):",
        " *   ki[0] = floor(2^52 r f(r)/v), ki[1] = 0, ki[i] = floor(2^52 x_{i-1}/x_i);",
        " *   wi[0] = v/f(r)/2^52, wi[i] = x_i/2^52;  fi[0] = 1, fi[i] = f(x_i);",
        " * each double correctly rounded (written as an exact hexadecimal literal).",
        " */",
        "#ifndef AUVFTC_ZIGGURAT_H",
        "#define AUVFTC_ZIGGURAT_H",
        "",
        "#include <stdint.h>",
        "",
        f"#define AUVFTC_ZIGGURAT_R {ZIGGURAT_R.hex()}      /* {ZIGGURAT_R:.17g} */",
        f"#define AUVFTC_ZIGGURAT_INV_R {inv_r.hex()}  /* {inv_r:.17g} = 1/r */",
        "",
        "static const uint64_t auvftc_ziggurat_ki[256] = {",
    ]
    for i in range(0, 256, 3):
        lines.append("    " + " ".join(f"UINT64_C(0x{k:016X})," for k in ki[i:i + 3]))
    lines += ["};", "", "static const double auvftc_ziggurat_wi[256] = {"]
    for i in range(0, 256, 2):
        lines.append("    " + " ".join(f"{w.hex()}," for w in wi[i:i + 2]))
    lines += ["};", "", "static const double auvftc_ziggurat_fi[256] = {"]
    for i in range(0, 256, 2):
        lines.append("    " + " ".join(f"{w.hex()}," for w in fi[i:i + 2]))
    lines += ["};", "", "#endif", ""]
    return "\n".join(lines)


def write_ziggurat_header(path: Path | None = None) -> Path:
    """Write :func:`ziggurat_header` to ``path`` (default :data:`ZIGGURAT_HEADER`)."""
    path = Path(path) if path is not None else ZIGGURAT_HEADER
    path.write_text(ziggurat_header(), encoding="utf-8", newline="\n")
    return path


@functools.cache
def _np_tables():
    ki, wi, fi, inv_r = ziggurat_tables()
    return (np.array(ki, dtype=np.uint64), np.array(wi, dtype=np.float64))


# -- the streams ------------------------------------------------------------------------

class Stream:
    """One random stream: numpy's PCG64 bit generator and auvftc's draws from it.

    ``standard_normal(n=None)`` and ``random()`` equal the C streams'
    ``auvftc_rng_normal`` and ``auvftc_rng_next_double`` bit for bit (and ``random()``
    equals numpy's ``Generator.random()``). Pickles and deep-copies as its position (the
    PCG64 state: two integers), so a copy continues with the same numbers.
    """

    __slots__ = ("_bg",)

    def __init__(self, bit_generator: np.random.PCG64) -> None:
        if not isinstance(bit_generator, np.random.PCG64):
            raise TypeError(f"a Stream needs a numpy PCG64, got {type(bit_generator).__name__}")
        self._bg = bit_generator

    @classmethod
    def from_seed_sequence(cls, seed_seq: np.random.SeedSequence) -> "Stream":
        """The stream of ``numpy.random.PCG64(seed_seq)``."""
        return cls(np.random.PCG64(seed_seq))

    @property
    def bit_generator(self) -> np.random.PCG64:
        return self._bg

    # pickling: the position only (no numpy objects in the pickle)
    def __getstate__(self):
        st = self._bg.state["state"]
        return {"state": int(st["state"]), "inc": int(st["inc"])}

    def __setstate__(self, state) -> None:
        bg = np.random.PCG64(0)
        bg.state = {"bit_generator": "PCG64",
                    "state": {"state": int(state["state"]), "inc": int(state["inc"])},
                    "has_uint32": 0, "uinteger": 0}
        self._bg = bg

    def __eq__(self, other) -> bool:
        return isinstance(other, Stream) and self.__getstate__() == other.__getstate__()

    __hash__ = None

    def __repr__(self) -> str:
        return f"Stream(state=0x{self.__getstate__()['state']:032x})"

    def random_raw(self, n: int | None = None):
        """The next 64-bit word (int), or n of them (uint64 array)."""
        return self._bg.random_raw(n)

    def random(self, n: int | None = None):
        """Uniform on [0, 1) with 53 bits: ``(next_uint64 >> 11) * 2**-53``; a float, or
        n of them (ndarray (n,))."""
        if n is None:
            return (self._bg.random_raw() >> 11) * _TWO_M53
        return (self._bg.random_raw(n) >> np.uint64(11)).astype(np.float64) * _TWO_M53

    def standard_normal(self, n: int | None = None):
        """A standard normal draw (float), or n of them (ndarray (n,)), from the ziggurat
        (module docstring); equal to the C ``auvftc_rng_normal`` bit for bit."""
        if n is None:
            return self._normal_one(self._bg.random_raw())
        n = int(n)
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        if n <= 16:
            raw = self._bg.random_raw
            return np.array([self._normal_one(raw()) for _ in range(n)], dtype=np.float64)
        return self._normal_many(n)

    # the scalar path: one draw starting with the word w
    def _normal_one(self, w: int) -> float:
        ki, wi, fi, inv_r = ziggurat_tables()
        while True:
            idx = w & 0xFF
            w >>= 8
            sign = w & 1
            rabs = (w >> 1) & _MASK52
            x = rabs * wi[idx]
            if sign:
                x = -x
            if rabs < ki[idx]:
                return x
            if idx == 0:
                return self._tail(rabs, inv_r)
            u = (self._bg.random_raw() >> 11) * _TWO_M53
            if (fi[idx - 1] - fi[idx]) * u + fi[idx] < math.exp(-0.5 * x * x):
                return x
            w = self._bg.random_raw()

    def _tail(self, rabs: int, inv_r: float) -> float:
        while True:
            xx = -inv_r * math.log1p(-((self._bg.random_raw() >> 11) * _TWO_M53))
            yy = -math.log1p(-((self._bg.random_raw() >> 11) * _TWO_M53))
            if yy + yy > xx * xx:
                return -(ZIGGURAT_R + xx) if (rabs >> 8) & 1 else ZIGGURAT_R + xx

    # the vectorised path: draws n words (the least the n draws can use), takes the fast
    # accepts in numpy and runs each rejection in Python on the following words, drawing
    # more words only when they are needed (never more than the draws consume, so the
    # bit generator ends exactly where the scalar path would)
    def _normal_many(self, n: int) -> np.ndarray:
        ki_np, wi_np = _np_tables()
        out = np.empty(n, dtype=np.float64)
        buf = self._bg.random_raw(n)
        xs, starts_ok = _fast(buf, ki_np, wi_np)
        bad = np.flatnonzero(~starts_ok)
        words = buf.tolist() if bad.size else None
        pos = 0            # next word of buf
        done = 0           # draws written
        ki, wi, fi, inv_r = ziggurat_tables()
        while done < n:
            k = int(np.searchsorted(bad, pos)) if bad.size else 0
            nxt = int(bad[k]) if k < bad.size else len(buf)
            take = min(nxt - pos, n - done)
            if take:
                out[done:done + take] = xs[pos:pos + take]
                done += take
                pos += take
                if done == n:
                    break
            if pos >= len(buf):
                # every remaining draw needs at least one word
                more = self._bg.random_raw(n - done)
                buf = np.concatenate([buf, more])
                xs, starts_ok = _fast(buf, ki_np, wi_np)
                bad = np.flatnonzero(~starts_ok)
                words = buf.tolist()
                continue
            # a rejected start at pos: the rest of this draw, per word, in Python
            w = words[pos]
            pos += 1
            while True:
                idx = w & 0xFF
                w >>= 8
                sign = w & 1
                rabs = (w >> 1) & _MASK52
                x = rabs * wi[idx]
                if sign:
                    x = -x
                if rabs < ki[idx]:
                    value = x
                    break
                # the words this draw needs next come from the buffer while it lasts;
                # beyond it, only the words this draw needs are drawn (the remaining
                # draws need at least one word each and are drawn at the top)
                if idx == 0:
                    value, pos = self._tail_buffered(rabs, inv_r, words, pos)
                    break
                if pos < len(words):
                    u = (words[pos] >> 11) * _TWO_M53
                    pos += 1
                else:
                    u = (self._bg.random_raw() >> 11) * _TWO_M53
                if (fi[idx - 1] - fi[idx]) * u + fi[idx] < math.exp(-0.5 * x * x):
                    value = x
                    break
                if pos < len(words):
                    w = words[pos]
                    pos += 1
                else:
                    w = self._bg.random_raw()
            out[done] = value
            done += 1
        return out

    def _tail_buffered(self, rabs, inv_r, words, pos):
        def next_word():
            nonlocal pos
            if pos < len(words):
                pos += 1
                return words[pos - 1]
            return self._bg.random_raw()

        while True:
            xx = -inv_r * math.log1p(-((next_word() >> 11) * _TWO_M53))
            yy = -math.log1p(-((next_word() >> 11) * _TWO_M53))
            if yy + yy > xx * xx:
                value = -(ZIGGURAT_R + xx) if (rabs >> 8) & 1 else ZIGGURAT_R + xx
                return value, pos


def _fast(buf: np.ndarray, ki: np.ndarray, wi: np.ndarray):
    """Per word of buf as the start of a draw: x and whether it is a fast accept."""
    idx = (buf & np.uint64(0xFF)).astype(np.intp)
    rest = buf >> np.uint64(8)
    rabs = (rest >> np.uint64(1)) & np.uint64(_MASK52)
    x = rabs.astype(np.float64) * wi[idx]
    np.negative(x, out=x, where=(rest & np.uint64(1)).astype(bool))
    return x, rabs < ki[idx]


def stream(seed) -> Stream:
    """The stream of ``numpy.random.PCG64(numpy.random.SeedSequence(seed))``: ``seed`` an
    int, a list of ints (e.g. ``[seed, i]``) or a SeedSequence."""
    if isinstance(seed, np.random.SeedSequence):
        return Stream.from_seed_sequence(seed)
    return Stream.from_seed_sequence(np.random.SeedSequence(seed))


def spawn_streams(seed, n: int) -> list[Stream]:
    """n independent streams: those of ``SeedSequence(seed).spawn(n)``."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return [Stream.from_seed_sequence(child) for child in ss.spawn(n)]
