"""System tools that pip cannot install (a C compiler, binutils, valgrind, wine): a test
that needs one asks for it with :func:`require_tool`.

Where the tool is missing the test is skipped with a one-line reason that names the
tool, its Debian package and what the test needed it for, so the README's test command
passes on a machine with only Python and pip. Under ``CI=true`` (the environment
variable ``CI`` set to ``true``, as CI runs ``.ci/run``) the same test fails instead: CI
installs every such tool (``.ci/run``'s ``apt-get install`` line), so a missing one there
is a broken CI set-up, not a reason to test less. A new tool a test needs goes into
:data:`DEBIAN_PACKAGES` here and into ``.ci/run``'s list.

Use it inside a test or a fixture, never at module level (a failure while a module is
imported stops the whole collection)::

    from system_tools import require_tool

    def test_runs_under_valgrind(tmp_path):
        valgrind = require_tool("valgrind", "runs the C host under memcheck")
        subprocess.run([valgrind, "--error-exitcode=1", ...], check=True)

    @pytest.fixture(scope="module", autouse=True)
    def _tools():                        # every test of the module needs them
        require_tool("gcc", "compiles tests/c/fmi2_host.c")

It returns the tool's full path. On Debian 12 the 64-bit Windows loader is the command
``wine`` (packages ``wine`` and ``wine64``; ``wine64`` alone installs only
``/usr/lib/wine/wine64``, off PATH): ask for ``require_tool("wine", ...)``. It runs a
64-bit console .exe (``wine prog.exe``, exit status passed through) with no wine32 and
no display; give it ``WINEPREFIX`` in a temporary folder (the first run there creates it,
about 5 s) and ``WINEDEBUG=-all`` (else it warns about the missing wine32).
"""

from __future__ import annotations

import os
import shutil

import pytest

#: command -> the Debian package that installs it (named in the skip/fail reason)
DEBIAN_PACKAGES = {
    "gcc": "gcc",
    "nm": "binutils",
    "readelf": "binutils",
    "objdump": "binutils",
    "valgrind": "valgrind",
    "wine": "wine wine64",
}


def in_ci() -> bool:
    """True under ``CI=true``: a missing system tool fails the test instead of skipping it."""
    return os.environ.get("CI", "").strip().lower() == "true"


def require_tool(name: str, why: str) -> str:
    """The full path of the command ``name`` on PATH. Where there is none: skip the
    calling test (``pytest.skip``) with a one-line reason naming ``name``, its Debian
    package and ``why`` (what the test needs it for); under ``CI=true`` fail it
    (``pytest.fail``) with the same reason."""
    path = shutil.which(name)
    if path is not None:
        return path
    package = DEBIAN_PACKAGES.get(name, name)
    reason = f"{name} not found on PATH (Debian: apt-get install {package}): the test {why}"
    if in_ci():
        pytest.fail(f"{reason}; CI=true: .ci/run must install it", pytrace=False)
    pytest.skip(reason)
