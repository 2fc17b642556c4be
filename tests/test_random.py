"""auvftc's random streams (SPEC §1, "Random streams"): auvftc.model.random and its C twin
standalone/c/auvftc_random.c draw the same numbers bit for bit; SeedSequence, PCG64 and
the uniform equal numpy's; the normals agree with numpy's standard_normal."""

from __future__ import annotations

import copy
import ctypes
import io
import math
import pickle
import subprocess

import numpy as np
import pytest

from auvftc import clib
from auvftc.model import random as R

C_DIR = R.ZIGGURAT_HEADER.parent
C_SOURCE = C_DIR / "auvftc_random.c"


class _Rng(ctypes.Structure):
    _fields_ = [("state_hi", ctypes.c_uint64), ("state_lo", ctypes.c_uint64),
                ("inc_hi", ctypes.c_uint64), ("inc_lo", ctypes.c_uint64)]


def _words(x) -> list[int]:
    """The 32-bit words numpy's SeedSequence makes of an int or a (nested) list of ints."""
    if isinstance(x, (list, tuple)):
        return [w for v in x for w in _words(v)]
    x = int(x)
    out = [x & 0xFFFFFFFF]
    x >>= 32
    while x:
        out.append(x & 0xFFFFFFFF)
        x >>= 32
    return out


@pytest.fixture(scope="module")
def clibrary(tmp_path_factory):
    """auvftc_random.c compiled with the project's flags (warnings are errors)."""
    cc = clib.compiler()
    if cc is None:
        pytest.skip("no C compiler")
    out = tmp_path_factory.mktemp("random") / "auvftc_random.so"
    cmd = [*cc.split(), *clib.CFLAGS, "-Werror", "-pedantic", "-o", str(out), str(C_SOURCE),
           *clib.LDFLAGS]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    lib = ctypes.CDLL(str(out))
    u32p, u64p, dblp, rngp = (ctypes.POINTER(ctypes.c_uint32), ctypes.c_void_p,
                              ctypes.c_void_p, ctypes.POINTER(_Rng))
    lib.auvftc_seed_sequence.argtypes = [u32p, ctypes.c_size_t, u32p, ctypes.c_size_t, u32p,
                                         ctypes.c_size_t]
    lib.auvftc_seed_sequence.restype = None
    lib.auvftc_rng_seed.argtypes = [rngp, u32p, ctypes.c_size_t, u32p, ctypes.c_size_t]
    lib.auvftc_rng_seed.restype = None
    lib.auvftc_seed_words.argtypes = [ctypes.c_uint64, u32p]
    lib.auvftc_seed_words.restype = ctypes.c_size_t
    for name, ptr in (("uint64", u64p), ("double", dblp), ("normal", dblp)):
        fn = getattr(lib, f"auvftc_rng_fill_{name}")
        fn.argtypes = [rngp, ptr, ctypes.c_size_t]
        fn.restype = None
    lib.auvftc_rng_normal.argtypes = [rngp]
    lib.auvftc_rng_normal.restype = ctypes.c_double
    lib.auvftc_rng_next_double.argtypes = [rngp]
    lib.auvftc_rng_next_double.restype = ctypes.c_double
    return lib


def _arr32(words):
    return (ctypes.c_uint32 * max(1, len(words)))(*words)


def c_stream(lib, entropy, spawn_key=()) -> _Rng:
    e, s = _words(entropy), _words(list(spawn_key))
    rng = _Rng()
    lib.auvftc_rng_seed(ctypes.byref(rng), _arr32(e), len(e), _arr32(s), len(s))
    return rng


def c_fill(lib, rng, kind, n):
    out = np.empty(n, dtype=np.uint64 if kind == "uint64" else np.float64)
    getattr(lib, f"auvftc_rng_fill_{kind}")(ctypes.byref(rng), out.ctypes.data, n)
    return out


def _state(rng: _Rng) -> tuple[int, int]:
    return (rng.state_hi << 64) | rng.state_lo, (rng.inc_hi << 64) | rng.inc_lo


SEEDS = [0, 1, 2, 7, 42, 12345, 2**31 - 1, 2**32 - 1, 2**32, 2**32 + 5, 2**40 + 3,
         2**63 + 11, 2**64 - 1]


# -- the tables ------------------------------------------------------------------------

def test_committed_header_equals_a_regeneration():
    assert R.ZIGGURAT_HEADER.read_text(encoding="utf-8") == R.ziggurat_header(), \
        "auvftc_ziggurat.h is stale: run auvftc.model.random.write_ziggurat_header()"


def test_tables_are_a_ziggurat():
    ki, wi, fi, inv_r = R.ziggurat_tables()
    assert len(ki) == len(wi) == len(fi) == 256
    assert wi[255] * 2.0**52 == R.ZIGGURAT_R and inv_r == 1.0 / R.ZIGGURAT_R
    x = [w * 2.0**52 for w in wi]
    assert all(x[i] < x[i + 1] for i in range(1, 255))          # layers widen downwards
    assert fi[0] == 1.0 and all(fi[i] > fi[i + 1] for i in range(255))
    for i in range(1, 256):
        assert fi[i] == pytest.approx(math.exp(-0.5 * x[i] ** 2), rel=1e-15)
    assert ki[1] == 0 and all(0 < k < 2**52 for k in ki[2:]) and 0 < ki[0] < 2**52
    # every layer has the same area v: the base (rectangle r x f(r) plus the tail) and
    # each rectangle x_i (f(x_{i-1}) - f(x_i)) -- the recursion closes at x_0 = 0
    v = wi[0] * 2.0**52 * fi[255]
    assert v == pytest.approx(0.00492867323397465, rel=1e-14)
    for i in range(2, 256):
        assert x[i] * (fi[i - 1] - fi[i]) == pytest.approx(v, rel=1e-12)
    assert x[1] * (1.0 - fi[1]) == pytest.approx(v, rel=1e-12)


# -- seeding and bits ------------------------------------------------------------------

@pytest.mark.parametrize("n_words", [1, 4, 8, 9])
def test_seed_sequence_words_equal_numpy(clibrary, n_words):
    cases = [(s, ()) for s in SEEDS + list(range(100))]
    cases += [([s, i], ()) for s in (0, 3, 2**33 + 1) for i in range(8)]
    cases += [([1, 2, 3, 4, 5, 6, 7], ()), ([], (1,)), (5, (0,)), (5, (1, 2)),
              (2**40, (3,)), ([9, 2**35], (2**33, 4)), (0, tuple(range(6)))]
    for entropy, key in cases:
        e, s = _words(entropy), _words(list(key))
        out = (ctypes.c_uint32 * n_words)()
        clibrary.auvftc_seed_sequence(_arr32(e), len(e), _arr32(s), len(s), out, n_words)
        ref = np.random.SeedSequence(entropy, spawn_key=key).generate_state(n_words)
        assert list(out) == ref.tolist(), (entropy, key)


def test_seed_sequence_spawned_children_equal_numpy(clibrary):
    for seed in (0, 17, 2**32 + 9):
        for child in np.random.SeedSequence(seed).spawn(3):
            for grandchild in [child, *child.spawn(2)]:
                e, s = _words(seed), list(grandchild.spawn_key)
                out = (ctypes.c_uint32 * 8)()
                clibrary.auvftc_seed_sequence(_arr32(e), len(e), _arr32(s), len(s), out, 8)
                assert list(out) == grandchild.generate_state(8).tolist()


def test_seed_words(clibrary):
    for seed in SEEDS:
        words = (ctypes.c_uint32 * 2)()
        n = clibrary.auvftc_seed_words(seed, words)
        assert list(words)[:n] == _words(seed)


@pytest.mark.parametrize("entropy, key", [(0, ()), (5, ()), (2**40 + 3, ()), ([7, 2], ()),
                                          (123, (1,)), (2**33, (0,)), (2**64 - 1, (2, 5))])
def test_pcg64_raw_equals_numpy(clibrary, entropy, key):
    ss = np.random.SeedSequence(entropy, spawn_key=key)
    bg = np.random.PCG64(ss)
    rng = c_stream(clibrary, entropy, key)
    assert _state(rng) == (bg.state["state"]["state"], bg.state["state"]["inc"])
    assert np.array_equal(c_fill(clibrary, rng, "uint64", 20000), bg.random_raw(20000))
    stream = R.stream(np.random.SeedSequence(entropy, spawn_key=key))
    assert np.array_equal(stream.random_raw(20000), c_fill(clibrary, c_stream(
        clibrary, entropy, key), "uint64", 20000))


@pytest.mark.parametrize("seed", [0, 9, 2**35])
def test_random_equals_numpy(clibrary, seed):
    ref = np.random.Generator(np.random.PCG64(seed)).random(5000)
    s = R.stream(seed)
    scalars = np.array([s.random() for _ in range(2000)])
    assert np.array_equal(np.concatenate([scalars, s.random(3000)]), ref)
    assert np.array_equal(c_fill(clibrary, c_stream(clibrary, seed), "double", 5000), ref)


def test_streams_from_seeds_are_numpys():
    for s, child in zip(R.spawn_streams(11, 3), np.random.SeedSequence(11).spawn(3)):
        assert np.array_equal(s.random_raw(50), np.random.PCG64(child).random_raw(50))
    assert np.array_equal(R.stream([4, 2]).random_raw(50),
                          np.random.PCG64(np.random.SeedSequence([4, 2])).random_raw(50))


# -- normals ---------------------------------------------------------------------------

def _reference_normals(bg: np.random.PCG64, n: int):
    """A plain per-draw transcription of the ziggurat (the module docstring's algorithm),
    independent of the Stream's vectorised bookkeeping; also counts the wedge and tail
    cases."""
    ki, wi, fi, inv_r = R.ziggurat_tables()
    u = lambda: (bg.random_raw() >> 11) * 2.0**-53        # noqa: E731
    out, wedges, tails = [], 0, 0
    for _ in range(n):
        while True:
            w = bg.random_raw()
            idx, sign, rabs = w & 0xFF, (w >> 8) & 1, (w >> 9) & (2**52 - 1)
            x = -(rabs * wi[idx]) if sign else rabs * wi[idx]
            if rabs < ki[idx]:
                break
            if idx == 0:
                tails += 1
                while True:
                    xx = -inv_r * math.log1p(-u())
                    yy = -math.log1p(-u())
                    if yy + yy > xx * xx:
                        break
                x = -(R.ZIGGURAT_R + xx) if (rabs >> 8) & 1 else R.ZIGGURAT_R + xx
                break
            wedges += 1
            if (fi[idx - 1] - fi[idx]) * u() + fi[idx] < math.exp(-0.5 * x * x):
                break
        out.append(x)
    return np.array(out), wedges, tails


def test_stream_equals_a_per_draw_reference():
    bg = np.random.PCG64(2024)
    ref, wedges, tails = _reference_normals(copy.deepcopy(bg), 200_000)
    assert wedges > 1000 and tails > 10
    s = R.Stream(bg)
    assert np.array_equal(s.standard_normal(200_000), ref)


@pytest.mark.parametrize("seed", [0, 1, 31337, 2**32 + 7])
def test_c_normals_equal_python_bitwise(clibrary, seed):
    n = 1_000_000
    s = R.stream(seed)
    py = s.standard_normal(n)
    rng = c_stream(clibrary, seed)
    c = c_fill(clibrary, rng, "normal", n)
    assert np.array_equal(py.view(np.uint64), c.view(np.uint64))
    # both streams end at the same position (they consumed the same words) ...
    st = s.bit_generator.state["state"]
    assert _state(rng) == (st["state"], st["inc"])
    # ... many more words than draws (wedges and tails), and the tail was hit
    assert (np.abs(py) > R.ZIGGURAT_R).sum() > 100
    assert clibrary.auvftc_rng_next_double(ctypes.byref(rng)) == s.random()


def test_scalar_small_and_vector_paths_are_one_stream(clibrary):
    a, b = R.stream(77), R.stream(77)
    mixed = [a.standard_normal() for _ in range(500)]
    mixed += list(a.standard_normal(3)) + list(a.standard_normal(4000)) + [a.random()]
    mixed += list(a.standard_normal(0)) + [a.standard_normal()]
    ref = list(b.standard_normal(4503)) + [b.random(), b.standard_normal()]
    assert np.array_equal(np.array(mixed), np.array(ref))
    rng = c_stream(clibrary, 77)
    c = [clibrary.auvftc_rng_normal(ctypes.byref(rng)) for _ in range(4503)]
    c += [clibrary.auvftc_rng_next_double(ctypes.byref(rng)),
          clibrary.auvftc_rng_normal(ctypes.byref(rng))]
    assert np.array_equal(np.array(c), np.array(ref))
    # small batches (the per-draw path) with many rejections among them
    a, b = R.stream(78), R.stream(78)
    small = np.concatenate([a.standard_normal(1 + k % 16) for k in range(8000)])
    assert np.array_equal(small, b.standard_normal(small.size))
    assert a == b
    assert isinstance(R.stream(1).standard_normal(), float)
    assert R.stream(1).standard_normal(5).shape == (5,)


@pytest.mark.parametrize("seed", [0, 5, 2**33])
def test_normals_agree_with_numpy_standard_normal(seed):
    """numpy's tables (computed in double precision) differ from ours (correctly rounded)
    by up to 1.7e-14 relative in the top layers (150 ULP in layer 1); the median is 2 ULP
    and the draws consume the same words (1e6 draws each, not a single misalignment)."""
    n = 1_000_000
    s = R.stream(seed)
    bg = np.random.PCG64(seed)
    ours, theirs = s.standard_normal(n), np.random.Generator(bg).standard_normal(n)
    ulp = np.abs(ours.view(np.int64) - theirs.view(np.int64))
    assert np.all(np.sign(ours) == np.sign(theirs))
    assert np.max(np.abs(ours - theirs) / np.abs(theirs)) < 2e-14
    assert np.median(ulp) <= 2 and np.mean(ulp <= 4) > 0.75 and ulp.max() <= 160
    assert s.bit_generator.state == bg.state


# -- state -----------------------------------------------------------------------------

def test_deterministic_and_seed_dependent():
    assert np.array_equal(R.stream(3).standard_normal(1000), R.stream(3).standard_normal(1000))
    assert not np.array_equal(R.stream(3).standard_normal(10), R.stream(4).standard_normal(10))


def test_pickle_and_deepcopy_mid_stream():
    from auvftc.fmi.state import _StateUnpickler
    s = R.stream(8)
    s.standard_normal(12345)
    s.random()
    blob = pickle.dumps(s, protocol=pickle.HIGHEST_PROTOCOL)
    assert b"numpy" not in blob                       # the position only
    restored = _StateUnpickler(io.BytesIO(blob), None).load()   # what FMU states admit
    copied = copy.deepcopy(s)
    assert restored == s and copied == s
    ref = s.standard_normal(5000)
    assert np.array_equal(restored.standard_normal(5000), ref)
    assert np.array_equal(copied.standard_normal(5000), ref)
    assert copied.bit_generator is not s.bit_generator
