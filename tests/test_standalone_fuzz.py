"""Hostile input for the standalone C FMUs.

(a) The TOML subset parser (auvftc_toml.c), which reads the model files and the
``settings`` String parameters a host may fill with any bytes: the driver
tests/c/toml_fuzz.c, compiled with gcc's -fsanitize=address,undefined where that works
(else plain, with valgrind's memcheck over a subset), gets thousands of seeded inputs --
random bytes, mutations of the project's TOML files and of hand-written edge cases, 1 MB
texts -- and must answer every one (OK or an error naming a line of the input) without a
crash, a sanitizer report or a hang. What it accepts must be what Python's tomllib reads
(same keys, kinds and numbers, bit for bit); the real files of models/ and scenarios/
must be accepted exactly when they keep to the subset, and refused otherwise with a
message naming the key and its line.

(b) The FMU inputs: through fmpy's FMU2Slave, every Real input and parameter of each
standalone FMU is set to random values including NaN, +-inf, 1e308, -0.0 and
subnormals, every String parameter to random bytes (valid UTF-8 and not), then the FMU
is stepped. Every call must return a status, an error must be logged naming the
variable, a non-finite input must give fmi2Error on fmi2SetReal and on the next
fmi2DoStep, and the outputs must be finite after every doStep that returned fmi2OK.
Each FMU runs in its own subprocess, so that a crash fails its test instead of taking
pytest down.
"""

from __future__ import annotations

import json
import math
import random
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from auvftc.paths import MODELS_DIR
from auvftc.standalone import STANDALONE_UNITS
from system_tools import require_tool

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the fuzz drivers are built and run on Linux")

ROOT = Path(__file__).resolve().parents[1]
C_DIR = ROOT / "src" / "auvftc" / "standalone" / "c"
DRIVER = Path(__file__).parent / "c" / "toml_fuzz.c"
SCENARIOS_DIR = ROOT / "scenarios"
SANITIZE = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all",
            "-fno-omit-frame-pointer")
SEED = 20240611
MB = 1 << 20


def real_files() -> list[Path]:
    files = sorted(MODELS_DIR.rglob("*.toml")) + sorted(SCENARIOS_DIR.glob("*.toml"))
    assert len(files) >= 10, files            # the corpus is the project's own files
    return files


# ---- the driver ------------------------------------------------------------------

class Driver:
    """toml_fuzz compiled; ``wrapper`` runs it under valgrind when there is no ASan."""

    def __init__(self, exe: Path, sanitized: bool, wrapper: tuple[str, ...] = ()):
        self.exe, self.sanitized, self.wrapper = exe, sanitized, wrapper

    def run(self, inputs: list[bytes], *, dump: bool = False, timeout: float = 120,
            wrapped: bool = False) -> list[str]:
        """The driver's answer line per input (and the --dump lines after each OK)."""
        cmd = [*(self.wrapper if wrapped else ()), str(self.exe), *(["--dump"] if dump else [])]
        stdin = b"".join(str(len(b)).encode() + b"\n" + b for b in inputs)
        try:
            run = subprocess.run(cmd, input=stdin, capture_output=True, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            done = (exc.stdout or b"").count(b"\n")
            raise AssertionError(f"the parser hung (over {timeout} s) after {done} answer "
                                 "lines") from None
        err = run.stderr.decode("utf-8", "replace")
        # split at new lines only: an error message quotes the input's key, which may
        # hold the other characters str.splitlines() breaks at (\v, \f, \x1c, ...)
        lines = run.stdout.decode("utf-8", "surrogateescape").split("\n")[:-1]
        heads = [ln for ln in lines if ln.startswith(("OK ", "ERR "))]
        where = ""
        if len(heads) < len(inputs):
            bad = inputs[len(heads)]
            where = f"; input {len(heads)} ({len(bad)} bytes) begins {bad[:200]!r}"
        assert run.returncode == 0, f"exit status {run.returncode}{where}:\n{err[-3000:]}"
        assert "AddressSanitizer" not in err and "runtime error" not in err, err[-3000:]
        assert len(heads) == len(inputs), f"{len(heads)} answers to {len(inputs)}{where}"
        return lines


def _compile(gcc: str, out: Path, flags: tuple[str, ...]) -> subprocess.CompletedProcess:
    return subprocess.run([gcc, "-std=c11", "-O1", "-g", "-Wall", "-Wextra", "-Werror",
                           *flags, "-I", str(C_DIR), "-o", str(out), str(DRIVER),
                           str(C_DIR / "auvftc_toml.c"),
                           str(C_DIR / "auvftc_core.c"), "-lm"], capture_output=True,
                          text=True)


@pytest.fixture(scope="module")
def driver(tmp_path_factory) -> Driver:
    """The driver under ASan + UBSan when gcc can build and run that here (checked on
    a real input and on a planted overflow, which the sanitizer must catch); else the
    plain driver, with valgrind for a subset."""
    gcc = require_tool("gcc", "compiles the TOML fuzz driver tests/c/toml_fuzz.c")
    tmp = tmp_path_factory.mktemp("toml_fuzz")
    plain = tmp / "toml_fuzz"
    built = _compile(gcc, plain, ())
    assert built.returncode == 0, built.stderr
    asan = tmp / "toml_fuzz_asan"
    if _compile(gcc, asan, SANITIZE).returncode == 0:
        probe = subprocess.run([str(asan)], input=b"3\na=1", capture_output=True)
        canary = tmp / "canary.c"
        canary.write_text("#include <stdlib.h>\nint main(void) { volatile char *p = "
                          "malloc(4); p[4] = 1; free((void *)p); return 0; }\n")
        caught = subprocess.run([gcc, *SANITIZE, "-o", str(tmp / "canary"), str(canary)],
                                capture_output=True)
        if caught.returncode == 0:
            caught = subprocess.run([str(tmp / "canary")], capture_output=True)
        if probe.returncode == 0 and probe.stdout == b"OK 1\n" and \
                b"heap-buffer-overflow" in caught.stderr:
            return Driver(asan, True)
    valgrind = require_tool("valgrind", "checks the TOML parser's memory accesses (gcc's "
                                        "-fsanitize=address does not work here)")
    return Driver(plain, False, (valgrind, "--error-exitcode=99", "--leak-check=full",
                                 "--errors-for-leak-kinds=definite", "-q"))


def parse_dump(lines: list[str], dump: bool = True) -> list:
    """Per input: ("ERR", message) or ("OK", {key: (kind, line, value)}) where value is
    a float, a bool, a str or a list (of floats, or of rows); without ``dump`` (the
    driver run without --dump) ("OK", number of entries)."""
    out, i = [], 0

    def unhex(field: str) -> str:
        return "" if field == "=" else bytes.fromhex(field).decode("utf-8", "surrogateescape")
    while i < len(lines):
        head = lines[i]
        i += 1
        if head.startswith("ERR "):
            out.append(("ERR", head[4:]))
            continue
        if not dump:
            out.append(("OK", int(head.split()[1])))
            continue
        entries = {}
        for _ in range(int(head.split()[1])):
            f = lines[i].split("\t")
            i += 1
            kind, line, number, is_int = f[1], int(f[2]), float(f[3]), int(f[4])
            count, rows, values = int(f[6]), int(f[7]), [float(x) for x in f[8:]]
            assert len(values) == count
            if kind == "number":
                value = (number, bool(is_int))
            elif kind == "bool":
                value = number == 1.0
            elif kind == "string":
                value = unhex(f[5])
            else:
                value = values if rows == 0 else [values[r * (count // rows):
                                                         (r + 1) * (count // rows)]
                                                  for r in range(rows)]
            entries[unhex(f[0])] = (kind, line, value)
        out.append(("OK", entries))
    return out


# ---- tomllib as the oracle ---------------------------------------------------------

def flatten(doc: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in doc.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def same_number(a: float, b: float) -> bool:
    """Bitwise the same double (NaN equal to NaN; -0.0 not equal to 0.0)."""
    return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) ==
                                                 math.copysign(1, b))


def agrees(ours: dict, theirs: dict) -> str | None:
    """Why the parser's entries differ from tomllib's flattened document, or None."""
    if set(ours) != set(theirs):
        return f"keys differ: {sorted(set(ours) ^ set(theirs))[:5]}"
    for key, (kind, _line, value) in ours.items():
        ref = theirs[key]
        if isinstance(ref, bool):
            ok = kind == "bool" and value == ref
        elif isinstance(ref, (int, float)):
            ok = kind == "number" and same_number(value[0], float(ref)) and \
                value[1] == isinstance(ref, int)
        elif isinstance(ref, str):
            ok = kind == "string" and value == ref
        elif isinstance(ref, list):
            flat = [x for row in ref for x in row] if ref and isinstance(ref[0], list) else ref
            got = [x for row in value for x in row] if value and isinstance(value[0], list) \
                else value
            ok = kind == "array" and len(flat) == len(got) and \
                all(same_number(a, float(b)) for a, b in zip(got, flat)) and \
                (isinstance(value[0], list) if value else True) == \
                (isinstance(ref[0], list) if ref else True)
        else:
            ok = False
        if not ok:
            return f"{key!r}: ours {kind} {value!r}, tomllib {ref!r}"
    return None


def numbers(xs) -> bool:
    return all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs)


def unsupported_value(value) -> bool:
    """A value outside the subset: a date or time, or an array that is not numbers or
    rows of numbers of equal length."""
    if isinstance(value, (bool, int, float, str)):
        return False
    if isinstance(value, list):
        if numbers(value):
            return False
        if value and all(isinstance(r, list) and numbers(r) for r in value):
            return len({len(r) for r in value}) != 1
        return True
    return True


def unsupported(text: str) -> bool:
    """Whether a valid TOML text leaves the subset (auvftc_toml.h): arrays of tables,
    multi-line strings, other values than the subset's (inline tables are in it)."""
    if re.search(r"^\s*\[\[", text, re.M) or '"""' in text or "'''" in text:
        return True
    return any(unsupported_value(v) for v in flatten(tomllib.loads(text)).values())


CLEAN = re.compile(rb"[\x00-\x08\x0b-\x1f\x7f]")


def clean(data: bytes) -> bool:
    """Text TOML itself accepts at the byte level: UTF-8 without control characters
    other than tab and new line (CR only before LF). The subset parser refuses anything
    else, so every text it accepts must be clean (asserted)."""
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return not CLEAN.search(data.replace(b"\r\n", b"\n"))


LINE_MESSAGE = re.compile(r"^line (\d+): (?:'([^']*)': )?\S")


def check_error(message: str, data: bytes) -> None:
    """An error names a line of the input (the text up to a NUL byte)."""
    text = data.split(b"\0", 1)[0]
    if len(text) > 4 * MB:
        assert message == "TOML text larger than 4 MiB", message
        return
    m = LINE_MESSAGE.match(message)
    assert m, f"message without a line: {message!r} for {data[:120]!r}"
    assert 1 <= int(m.group(1)) <= text.count(b"\n") + 1, (message, data[:120])


# ---- (a) the real files --------------------------------------------------------------

def test_real_files_are_read_as_tomllib_reads_them_or_refused_naming_key_and_line(driver):
    files = real_files()
    outcome = {}
    for path in files:
        lines = driver.run([path.read_bytes()], dump=True)
        (status, value), = parse_dump(lines)
        text = path.read_text()
        if unsupported(text):
            assert status == "ERR", f"{path.name}: uses features outside the subset, " \
                                    "yet accepted"
            m = LINE_MESSAGE.match(value)
            assert m and m.group(2), f"{path.name}: {value!r} names no key and line"
            line, key = int(m.group(1)), m.group(2)
            source = text.splitlines()[line - 1]
            # the line the message names holds the key (its last part) and the feature
            assert key.split(".")[-1] in source, (path.name, value, source)
            assert "not supported" in value, value
            assert ("[[" in source) == ("arrays of tables" in value), (value, source)
        else:
            assert status == "OK", f"{path.name}: within the subset, refused: {value}"
            why = agrees(value, flatten(tomllib.loads(text)))
            assert why is None, f"{path.name}: {why}"
            for key, (_kind, line, _v) in value.items():
                # each entry remembers the line its key is on
                assert key.split(".")[-1].strip('"') in text.splitlines()[line - 1], \
                    (path.name, key, line)
        outcome[path] = status
    # both cases occur: the models are in the subset, the scenarios are not
    assert outcome[MODELS_DIR / "thesis_code.toml"] == "OK"
    assert outcome[SCENARIOS_DIR / "e4_2.toml"] == "ERR"
    assert sum(s == "OK" for s in outcome.values()) >= 5


def into_subset(text: str) -> str:
    """A scenario rewritten into the subset: the k-th [[name]] element as the table
    [name_k], its sub-tables [name.sub] as [name_k.sub] (the same document otherwise)."""
    out, count = [], {}
    for line in text.splitlines():
        m = re.match(r"^\[\[(\w+)\]\]\s*$", line)
        if m:
            count[m.group(1)] = count.get(m.group(1), 0) + 1
            line = f"[{m.group(1)}_{count[m.group(1)]}]"
        else:
            m = re.match(r"^\[(\w+)\.", line)
            if m and m.group(1) in count:
                line = f"[{m.group(1)}_{count[m.group(1)]}." + line[len(m.group(0)):]
        out.append(line)
    return "\n".join(out) + "\n"


def subset_versions() -> list[tuple[str, str]]:
    """Every scenario rewritten into the subset (:func:`into_subset`)."""
    out = []
    for path in sorted(SCENARIOS_DIR.glob("*.toml")):
        text = into_subset(path.read_text())
        tomllib.loads(text)                      # still TOML
        assert not unsupported(text), path.name
        out.append((path.name, text))
    return out


def test_scenarios_rewritten_into_the_subset_match_tomllib(driver):
    versions = subset_versions()
    assert len(versions) == len(list(SCENARIOS_DIR.glob("*.toml")))
    answers = parse_dump(driver.run([t.encode() for _, t in versions], dump=True))
    for (name, text), (status, value) in zip(versions, answers):
        assert status == "OK", f"{name}: {value}"
        why = agrees(value, flatten(tomllib.loads(text)))
        assert why is None, f"{name}: {why}"


#: a line outside the subset, the key the refusal names (in [mass]) and its reason
FOREIGN_LINES = [
    ('names = ["a", "b"]', "names", "only arrays of numbers"),
    ("flags = [true, false]", "flags", "only arrays of numbers"),
    ("when = 1979-05-27", "when", "dates, times"),
    ('text = """x"""', "text", "multi-line strings"),
    ("ragged = [[1.0], [1.0, 2.0]]", "ragged", "equal lengths"),
    ("cube = [[[1.0]]]", "cube", "nested deeper"),
    ("opts = { a = 1, b = [1, 'x'] }", "opts.b", "only arrays of numbers"),
]


@pytest.mark.parametrize("line, key, why", FOREIGN_LINES,
                         ids=[k for _, k, _ in FOREIGN_LINES])
def test_a_feature_outside_the_subset_is_refused_naming_its_key_and_line(driver, line, key,
                                                                         why):
    """The line put into a real model file, in its [mass] table: refused, with the
    full key, the line it is on and the reason."""
    lines = (MODELS_DIR / "thesis_code.toml").read_text().splitlines()
    at = next(n for n, ln in enumerate(lines) if ln.strip() == "[mass]") + 1
    lines.insert(at, line)
    text = "\n".join(lines) + "\n"
    (status, message), = parse_dump(driver.run([text.encode()]))
    assert status == "ERR"
    assert message.startswith(f"line {at + 1}: 'mass.{key}': "), message
    assert why in message, message


# ---- (a) fuzzing ---------------------------------------------------------------------

EDGE_CASES = [
    b"", b"# only a comment\n", b"a = 1", b"a = 'x'", b'a = "x"', b"\xef\xbb\xbfa = 1",
    b'a = "unterminated', b"a = 'unterminated", b'a = "esc\\', b'a = "\\u0041"',
    b'a = """multi\nline"""', b"a = '''lit'''", b"a = [1, 2", b"a = [[1, 2], [3",
    b"a = [" * 100, b"[" * 10000, b"a = " + b"[" * 100000, b"a = [[[1]]]",
    b"a = [[1], [1, 2]]", b"a = [1, [2]]", b"a = [[1], 2]", b"a = [1, 'x']",
    b"a = [true]", b"a = {b = 1}", b"[[a]]\nb = 1", b"[[a", b"a = 1979-05-27",
    b"a = 07:32:00", b"a = 1e999999", b"a = -1e309", b"a = 4.9e-324", b"a = 2.5e-320",
    b"a = 123456789012345678901234567890", b"a = 0x" + b"f" * 40, b"a = " + b"9" * 200,
    b"a = 0x-1", b"a = 0b102", b"a = 0o8", b"a = +0x1", b"a = 1_000", b"a = _1",
    b"a = 1_", b"a = 1__0", b"a = 1_e5", b"a = --1", b"a = .5", b"a = 5.", b"a = 01",
    b"a = -0.0", b"a = nan\nb = -inf\nc = +inf\nd = -nan", b"a = infinity",
    b"a = 1\x00b = 2", b"\x00", b"a = '\x00'", b"k" * 200 + b" = 1",
    b'"' + b"k" * 200 + b'" = 1', b"[" + b"k" * 200 + b"]\nx = 1", b"a." * 100 + b"b = 1",
    b"[t]\n" + b"x" * 150 + b" = 1", b"=1", b"a", b"a =", b"a = \n", b"[a", b"[]",
    b"[a]]", b"[a] x", b"a = 1 2", b"a = 1\na = 2", b"a = 1\n[a]", b"[a]\n[a]",
    b"a.b = 1\na = 2", b"a = 1\r", b"a = 1\r\nb = 2\r\n", b"a = [\n1,\n# c\n2,\n]",
    b"a = [1,,2]", b"a = [,]", b"a = []", b"a = [[]]", b"a = truex", b"a = true",
    b"a = false # c", b'a = "\xff\xfe"', b"\xff\xfe\xfd = 1", b"'' = 1", b'"" = 1',
    b"a . b . c = 1", b'"a.b" = 1', b"a = 'x' 'y'", b"\t\ta\t=\t1\t",
]

HUGE = [
    b'a = "' + b"x" * MB + b'"',                           # a 1 MB string
    b"a = [" + b"1.5, " * (MB // 5) + b"]",                 # a 1 MB array
    b"a = [" + b"[1, 2], " * (MB // 8) + b"]",              # a matrix of 131072 rows
    b"#" * MB, b"\n" * MB, b" " * MB + b"a = 1",
    b"".join(b"k%d = 1\n" % i for i in range(MB // 9)),     # 116508 keys
    b"".join(b"[t%d]\n" % i for i in range(MB // 8)),       # 131072 tables
    b"[t]\n" * (MB // 4),                                    # one table, declared again
    b"a = " + b"[" * MB, b"a" * MB + b" = 1", b"a = " + b"1" * MB,
    b"a = 1\n" + b"\x00" * MB,
    b"#" * (4 * MB + 1),                                    # over the 4 MiB bound
]

TOKENS = [b"[", b"]", b"[[", b"]]", b"=", b'"', b"'", b"\n", b"#", b"{", b"}", b",", b".",
          b"\\", b"1e400", b"-0.0", b"nan", b"inf", b"0x", b"_", b"\r", b"\t", b"\x00",
          b"\xff", b"true", b" = ", b"[1, 2]", b"[[1], [2]]", b'"\\n"', b"\r\n"]


def mutate(data: bytes, rng: random.Random) -> bytes:
    """One to four byte flips, truncations, insertions (tokens or random bytes),
    duplications or deletions of a slice."""
    d = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        n, op = len(d), rng.randrange(6)
        p = rng.randrange(n + 1)
        if op == 0 and n:
            d[min(p, n - 1)] ^= 1 << rng.randrange(8)
        elif op == 1:
            del d[p:]
        elif op == 2:
            d[p:p] = rng.choice(TOKENS)
        elif op == 3:
            d[p:p] = d[p:rng.randrange(p, n + 1)]
        elif op == 4:
            del d[p:rng.randrange(p, min(n, p + 40) + 1)]
        else:
            d[p:p] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
    return bytes(d)


def fuzz_inputs() -> list[bytes]:
    """The seeded corpus: random bytes (random lengths, also biased to TOML's
    punctuation), mutations of the real files and of the edge cases."""
    rng = random.Random(SEED)
    seeds = [p.read_bytes() for p in real_files()] + [t.encode() for _, t in subset_versions()]
    out = []
    for _ in range(1500):
        out.append(bytes(rng.randrange(256) for _ in range(rng.randrange(200))))
    alphabet = b"ab1.e+-_[]{}=\"'#\n \\0x,"
    for _ in range(1500):
        out.append(bytes(rng.choice(alphabet) for _ in range(rng.randrange(200))))
    for _ in range(12000):
        out.append(mutate(rng.choice(seeds), rng))
    for _ in range(1500):
        out.append(mutate(rng.choice(EDGE_CASES), rng))
    return out


def test_fuzz_no_crash_no_hang_every_input_answered(driver):
    inputs = EDGE_CASES + fuzz_inputs()
    assert len(inputs) >= 16000
    lines = driver.run(inputs, dump=True, timeout=240)
    answers = parse_dump(lines)
    accepted = compared = 0
    for data, (status, value) in zip(inputs, answers):
        if status == "ERR":
            check_error(value, data)
            continue
        accepted += 1
        text = data.split(b"\0", 1)[0]
        assert clean(text), f"accepted a text that is not clean UTF-8: {text[:300]!r}"
        # what the parser accepts is TOML, and it reads it as tomllib does
        try:
            ref = tomllib.loads(text.decode())
        except tomllib.TOMLDecodeError as exc:
            raise AssertionError(f"accepted what is not TOML ({exc}): {text[:300]!r}")
        why = agrees(value, flatten(ref))
        assert why is None, f"{why}: {text[:300]!r}"
        compared += 1
    # the mutants are not all trivially refused: a good share parses (2759 with this
    # seed), and every accepted text is clean UTF-8 (the parser refuses control
    # characters and bad UTF-8 as TOML does), so every one is compared with tomllib
    assert accepted == compared and compared > 2000, (accepted, compared)


def test_huge_inputs_are_answered_quickly(driver):
    """1 MB texts of each shape (a string, an array, a matrix, comments, keys, tables,
    nesting, one long key or number) and one over the 4 MiB bound: every one answered
    within the timeout (no quadratic work), with the bounds the header promises."""
    answers = parse_dump(driver.run(HUGE, timeout=60), dump=False)
    got = answers
    for data, (status, value) in zip(HUGE, answers):
        if status == "ERR":
            check_error(value, data)
    assert got[0] == ("OK", 1) and got[1] == ("OK", 1) and got[2] == ("OK", 1)
    assert got[3] == ("OK", 0) and got[4] == ("OK", 0) and got[5] == ("OK", 1)
    assert got[6][0] == "ERR" and "more than 4096 keys" in got[6][1]
    assert got[7][0] == "ERR" and "more than 4096 tables" in got[7][1]
    assert got[8] == ("ERR", "line 2: 't': table declared twice")
    assert got[9][0] == "ERR" and "nested deeper" in got[9][1]
    assert got[10][0] == "ERR" and "key too long" in got[10][1]
    assert got[11][0] == "ERR" and "number too long" in got[11][1]
    assert got[12] == ("OK", 1)                    # the text ends at the NUL
    assert got[13] == ("ERR", "TOML text larger than 4 MiB")


def test_model_files_with_a_nul_byte_or_over_4_mib_are_refused(driver, tmp_path):
    """auvftc_read_file, the model files' reader: a NUL byte (which would cut the text
    short) and a file over the bound are refused with the path named, not parsed."""
    cases = {"nul.toml": (b"[mass]\nM = 1\x00\n", "contains a NUL byte"),
             "big.toml": (b"#" * (4 * MB + 10), "is larger than 4 MiB"),
             "fine.toml": (b"[mass]\nM = 1\n", None)}
    for name, (data, why) in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        run = subprocess.run([str(driver.exe), "--file", str(path)], capture_output=True,
                             text=True, timeout=60)
        assert run.returncode == 0, run.stderr[-2000:]
        if why is None:
            assert run.stdout == "OK 1\n"
        else:
            assert run.stdout.startswith(f"ERR '{path}' {why}"), run.stdout
    run = subprocess.run([str(driver.exe), "--file", str(tmp_path / "missing.toml")],
                         capture_output=True, text=True, timeout=60)
    assert run.stdout.startswith("ERR cannot open"), run.stdout


def test_under_valgrind(driver, tmp_path):
    """valgrind's memcheck on the plain (unsanitised) driver: the edge cases always, and
    a subset of the fuzz corpus where ASan is not there to check them all (valgrind is
    about 50 times slower)."""
    if driver.wrapper:
        plain = driver
    else:
        gcc = require_tool("gcc", "compiles the TOML fuzz driver tests/c/toml_fuzz.c")
        valgrind = require_tool("valgrind", "checks the TOML parser's memory accesses")
        exe = tmp_path / "toml_fuzz"
        built = _compile(gcc, exe, ())
        assert built.returncode == 0, built.stderr
        plain = Driver(exe, False, (valgrind, "--error-exitcode=99", "--leak-check=full",
                                    "--errors-for-leak-kinds=definite", "-q"))
    extra = [] if driver.sanitized else fuzz_inputs()[::40] + HUGE[:3]
    plain.run(EDGE_CASES + extra, wrapped=True, timeout=600)


# ---- (b) the FMU inputs --------------------------------------------------------------

#: rounds (instances) per FMU and steps per round: seeded, about 1 s per unit
FMU_ROUNDS = 300
FMU_STEPS = 20

#: the per-FMU fuzzer, run as its own process (a crash there is a failed test here). It
#: prints one JSON line: the contract violations it saw and what it did.
WORKER = r'''
import json, math, random, re, struct, sys, tempfile
from ctypes import byref, c_double
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE,
                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE, fmi2Real, fmi2String, fmi2ValueReference, free)
from fmpy.logging import addLoggerProxy

fmu, seed, rounds, steps, seeds_file = sys.argv[1:6]
rounds, steps = int(rounds), int(steps)
toml_seeds = json.loads(open(seeds_file).read())
rng = random.Random(int(seed))
md = read_model_description(fmu)
unzip = extract(fmu, tempfile.mkdtemp())
V = md.modelVariables
real_params = [v for v in V if v.type == "Real" and v.causality == "parameter"]
str_params = [v for v in V if v.type == "String" and v.causality == "parameter"]
inputs = [v for v in V if v.type == "Real" and v.causality == "input"]
outputs = [v for v in V if v.type == "Real" and v.causality == "output"]

LOG = []
def on_log(env, name, status, category, message):
    LOG.append((int(status), (message or b"").decode("utf-8", "replace")))
callbacks = fmi2CallbackFunctions()
callbacks.logger = fmi2CallbackLoggerTYPE(on_log)
callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
addLoggerProxy(byref(callbacks))          # formats the messages' printf arguments

SPECIAL = [math.nan, math.inf, -math.inf, 1e308, -1e308, -0.0, 0.0, 5e-324, -5e-324,
           2.2250738585072014e-308, 1e-310, 1e-300, 1e300, 1.0, -1.0, 0.5, 200.0]

def nasty():
    r = rng.random()
    if r < 0.6:
        return rng.choice(SPECIAL)
    if r < 0.8:
        return struct.unpack("<d", rng.randbytes(8))[0]       # any bit pattern, NaN payloads
    return rng.uniform(-1e3, 1e3)

def realistic(name, k, i):
    if name.startswith(("tau", "u.")):
        return 80.0 * math.sin(0.3 * k + i)
    if name.startswith("gamma"):
        return 0.8 + 0.2 * math.cos(0.2 * k + i)
    if name.startswith("Pw_diag"):
        return 1e-4 * (1.0 + math.sin(0.2 * k + i))
    return 0.5 * math.sin(0.1 * k + i)

def mutate(d):
    d = bytearray(d)
    for _ in range(rng.randint(1, 4)):
        n, op = len(d), rng.randrange(4)
        p = rng.randrange(n + 1)
        if op == 0 and n:
            d[min(p, n - 1)] ^= 1 << rng.randrange(8)
        elif op == 1:
            del d[p:]
        elif op == 2:
            d[p:p] = rng.randbytes(rng.randint(1, 8))
        else:
            d[p:p] = d[p:rng.randrange(p, n + 1)]
    return bytes(d)

def random_string(v):
    """Bytes for a String parameter: any bytes (mostly not UTF-8), valid UTF-8 text,
    mutated TOML (for settings), 1 kB / 100 kB, a mutated start value (a near miss)."""
    r = rng.random()
    if r < 0.25:
        b = rng.randbytes(rng.randrange(64))
    elif r < 0.45:
        b = "".join(chr(rng.randrange(1, 0x3000)) for _ in range(rng.randrange(40))).encode()
    elif r < 0.7:
        b = mutate(rng.choice(toml_seeds).encode())
    elif r < 0.75:
        b = b"x" * rng.choice([1000, 100000])
    else:
        b = mutate((v.start or "").encode())
    return b.replace(b"\0", b"")                 # a C string ends at its NUL

def names(message, name):
    """The message names the variable: 'name', a range 'base[1]'..'base[n]', or the
    bare name as a word."""
    base = name.split("[")[0]
    return f"'{name}'" in message or f"'{base}[" in message or \
        re.search(rf"(?<![\w.]){re.escape(name)}(?![\w\[])", message) is not None

violations = []
counts = {"rounds": 0, "steps": 0, "ok_steps": 0, "init_errors": 0, "input_refusals": 0,
          "step_errors": 0, "set_calls": 0, "indirect": []}

def fail(msg):
    if len(violations) < 30:
        violations.append(msg)

def status_of(fn, *args):
    """The FMI status of a raw call (fmpy raises for fmi2Error and worse)."""
    try:
        fn(*args)
        return 0
    except FMICallException as exc:
        return exc.status

def one(vr, ctype, value):
    return (fmi2ValueReference * 1)(vr), 1, (ctype * 1)(value)

for rnd in range(rounds):
    counts["rounds"] += 1
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"fuzz{rnd}")
    s.instantiate(callbacks=callbacks, loggingOn=False)
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    # a third of the rounds fuzz only the inputs, a third about one parameter, a third many
    kind = rng.random()
    single = 1.0 / max(1, len(real_params) + len(str_params))
    p_real = 0.0 if kind < 0.34 else single if kind < 0.67 else 0.15
    p_str = 0.0 if kind < 0.34 else single if kind < 0.67 else 0.3
    fuzzed = []
    for v in real_params:
        if rng.random() < p_real:
            x = nasty()
            fuzzed.append(v.name)
            st = status_of(s.fmi2SetReal, s.component, *one(v.valueReference, fmi2Real, x))
            counts["set_calls"] += 1
            if st not in (0, 1, 3):
                fail(f"round {rnd}: setReal parameter {v.name} = {x!r}: status {st}")
    for v in str_params:
        if rng.random() < p_str:
            fuzzed.append(v.name)
            st = status_of(s.fmi2SetString, s.component,
                           *one(v.valueReference, fmi2String, random_string(v)))
            counts["set_calls"] += 1
            if st not in (0, 1, 3):
                fail(f"round {rnd}: setString {v.name}: status {st}")
    del LOG[:]
    st = status_of(s.fmi2ExitInitializationMode, s.component)
    if st not in (0, 1, 3):
        fail(f"round {rnd}: exitInitializationMode status {st}")
    if st == 3:
        counts["init_errors"] += 1
        errs = [m for k, m in LOG if k >= 3]
        if not fuzzed:
            fail(f"round {rnd}: the start values were refused: {errs[:1]}")
        elif not errs:
            fail(f"round {rnd}: exitInitializationMode failed without logging an error")
        elif not any(names(m, n) for m in errs for n in fuzzed):
            # a constraint between parameters may name the other one ('pw_max' must be
            # >= pw_min): it must still name a parameter of the FMU
            if any(names(m, v.name) for m in errs for v in V if v.causality == "parameter"):
                if len(counts["indirect"]) < 5:
                    counts["indirect"].append([fuzzed[:6], errs[0][:200]])
            else:
                fail(f"round {rnd}: exitInitializationMode error naming no variable "
                     f"(fuzzed {fuzzed[:6]}): {errs[0][:300]}")
        status_of(s.fmi2Terminate, s.component)
        s.fmi2FreeInstance(s.component)
        continue
    t = 0.0
    for k in range(steps):
        bad = []
        for i, v in enumerate(inputs):
            x = nasty() if rng.random() < 0.1 else realistic(v.name, k, i)
            del LOG[:]
            st = status_of(s.fmi2SetReal, s.component, *one(v.valueReference, fmi2Real, x))
            counts["set_calls"] += 1
            if math.isfinite(x):
                if st != 0:
                    fail(f"round {rnd} step {k}: finite input {v.name} = {x!r}: status {st}")
                continue
            counts["input_refusals"] += 1
            bad.append(v.name)
            if st != 3:
                fail(f"round {rnd} step {k}: non-finite input {v.name} = {x!r}: status {st}, "
                     "not fmi2Error")
            if not any(lvl >= 3 and f"'{v.name}'" in m for lvl, m in LOG):
                fail(f"round {rnd} step {k}: the refusal of {v.name} is not logged with its "
                     f"name: {LOG[-1:]}")
        # mostly the usual step sizes; sometimes a hostile one (0, negative, NaN, 1e308)
        h = rng.choice([0.2, 0.2, 0.2, 0.05, 1.0]) if rng.random() > 0.05 else nasty()
        del LOG[:]
        st = status_of(s.fmi2DoStep, s.component, c_double(t), c_double(h), 1)
        counts["steps"] += 1
        if st not in (0, 1, 3):
            fail(f"round {rnd} step {k}: doStep status {st}")
        if bad:
            if st != 3:
                fail(f"round {rnd} step {k}: doStep after the non-finite {bad}: status {st}")
            elif not any(f"'{bad[0]}'" in m for _, m in LOG):
                fail(f"round {rnd} step {k}: the doStep refusal does not name {bad[0]}: "
                     f"{LOG[-1:]}")
        if not (h > 0 and math.isfinite(h)) and st != 3:
            fail(f"round {rnd} step {k}: doStep over h = {h!r}: status {st}")
        if st == 3:
            counts["step_errors"] += 1
            if not any(lvl >= 3 for lvl, _ in LOG):
                fail(f"round {rnd} step {k}: a doStep error without a logged error")
        if st == 0:
            counts["ok_steps"] += 1
            t += h
            ys = s.getReal([v.valueReference for v in outputs])
            off = [v.name for v, y in zip(outputs, ys) if not math.isfinite(y)]
            if off:
                fail(f"round {rnd} step {k}: doStep returned fmi2OK with outputs {off[:5]} "
                     "not finite")
    status_of(s.fmi2Terminate, s.component)
    s.fmi2FreeInstance(s.component)
print(json.dumps({"violations": violations, "counts": counts}))
'''


@pytest.fixture(scope="module")
def fmu_worker(tmp_path_factory):
    """The worker script and its TOML seeds (the observer and model files, the
    scenarios in the subset: mutated, they reach deep into the settings parser)."""
    tmp = tmp_path_factory.mktemp("fmu_fuzz")
    script = tmp / "fuzz_fmu.py"
    script.write_text(WORKER)
    seeds = tmp / "toml_seeds.json"
    seeds.write_text(json.dumps([p.read_text() for p in sorted(MODELS_DIR.rglob("*.toml"))]
                                + [t for _, t in subset_versions()]))
    return script, seeds


@pytest.mark.parametrize("name", list(STANDALONE_UNITS))
def test_hostile_inputs_and_parameters_through_fmpy(standalone_dir, fmu_worker, name):
    script, seeds = fmu_worker
    fmu = standalone_dir / f"{name}.fmu"
    # a per-unit seed: each unit sees its own stream, the same on every run
    seed = SEED + sum(name.encode())
    run = subprocess.run([sys.executable, str(script), str(fmu), str(seed), str(FMU_ROUNDS),
                          str(FMU_STEPS), str(seeds)], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, (f"the fuzzed {name} FMU crashed the process (exit status "
                                 f"{run.returncode}):\n{run.stderr[-3000:]}")
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["violations"] == [], "\n".join(report["violations"])
    c = report["counts"]
    assert c["rounds"] == FMU_ROUNDS
    # the fuzzing reached every path: refused and accepted parameter sets, refused
    # inputs, steps that failed and many that succeeded (with their outputs checked)
    assert c["init_errors"] >= FMU_ROUNDS // 10, c
    assert c["ok_steps"] >= FMU_ROUNDS * FMU_STEPS // 4, c
    assert c["input_refusals"] >= 20 and c["step_errors"] >= 20, c


@pytest.mark.parametrize("text", [
    b"a = {b = 1}\na.c = 2\n", b"a = {b = 1}\n[a]\nc = 2\n", b"a = {b = 1}\n[a.c]\nd = 1\n",
    b"a = {b = {c = 1}}\na.b.d = 2\n", b"a = {}\na.b = 1\n"])
def test_an_inline_table_cannot_be_extended(driver, text):
    """TOML forbids adding keys to an inline table after its closing brace (tomllib
    refuses every one of these); the parser says which table."""
    with pytest.raises(tomllib.TOMLDecodeError):
        tomllib.loads(text.decode())
    (answer,) = driver.run([text])
    assert answer.startswith("ERR") and "inline table 'a" in answer and \
        "cannot be extended" in answer, answer
