"""The documentation stays self-contained and its cross-references resolve.

* Every citation of the project's specification ("SPEC §n", "SPEC §n.m", lists such as
  "SPEC §3, §7", ranges such as "SPEC §4–§5" or "SPEC §4-5", and the older spelling
  "SPEC.md §n") in src/, fmus/, tests/, docs/, scenarios/, models/, examples/ and
  README.md names a numbered heading of docs/spec.md.
* No file of the repository (tracked, or new and not ignored) points to the
  specification outside the repository it was written from.
* Every relative Markdown link in README.md and docs/*.md points to an existing file
  inside the repository, and every anchor into a Markdown file (docs/spec.md above all)
  names one of its headings under GitHub's anchor rules.

The last test runs the checkers on a temporary copy with planted errors, so that a
checker which silently finds nothing cannot pass.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import unicodedata
from pathlib import Path
from urllib.parse import unquote

import pytest

REPO = Path(__file__).resolve().parents[1]
SPEC = Path("docs") / "spec.md"
THIS = Path(__file__).resolve()

#: where citations of the specification are collected (relative to the repository root)
CITING_DIRS = ("src", "fmus", "tests", "docs", "scenarios", "models", "examples")
CITING_FILES = ("README.md",)
#: strings that mean "the specification outside this repository"
OUTSIDE_SPEC = ("../shared", "shared/SPEC")

# ---- citations ------------------------------------------------------------------------

_NUM = r"\d+(?:\.\d+)*"
#: "SPEC §4", "SPEC.md §1", "SPEC §4.3", "SPEC §3, §7", "SPEC §3 and §6", "SPEC §4–§5", "SPEC §4-5"
_CITATION = re.compile(
    rf"SPEC(?:\.md)?\s*(§\s*{_NUM}(?:\s*(?:,|and)\s*§\s*{_NUM}|\s*[–—-]\s*§?\s*{_NUM})*)")
_PART = re.compile(rf"(,|and|[–—-])?\s*§?\s*({_NUM})")


def _expand_range(a: str, b: str) -> list[str]:
    """'4'..'6' -> 4, 5, 6; '4.1'..'4.3' -> 4.1, 4.2, 4.3; otherwise both ends."""
    pa, pb = a.split("."), b.split(".")
    if len(pa) == len(pb) and pa[:-1] == pb[:-1] and int(pa[-1]) <= int(pb[-1]):
        head = ".".join(pa[:-1])
        return [f"{head}.{i}" if head else str(i) for i in range(int(pa[-1]), int(pb[-1]) + 1)]
    return [a, b]


def citations(text: str) -> list[tuple[str, int, str]]:
    """(section number, line, cited text) for every citation of the specification."""
    out = []
    for m in _CITATION.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        nums: list[str] = []
        for sep, num in _PART.findall(m.group(1)):
            if sep and sep in "–—-" and nums:
                nums[-1:] = _expand_range(nums[-1], num)
            else:
                nums.append(num)
        out += [(n, line, m.group(0)) for n in nums]
    return out


def _strip_fences(text: str) -> str:
    """The text with fenced code blocks blanked (line count kept)."""
    out, fence = [], None
    for line in text.splitlines():
        s = line.lstrip()
        if fence is None and (s.startswith("```") or s.startswith("~~~")):
            fence = s[:3]
            out.append("")
        elif fence is not None:
            if s.startswith(fence):
                fence = None
            out.append("")
        else:
            out.append(line)
    return "\n".join(out)


def _headings(md: str) -> list[tuple[int, str]]:
    """(level, text) of the ATX headings outside code fences."""
    hs = []
    for line in _strip_fences(md).splitlines():
        m = re.match(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$", line)
        if m:
            hs.append((len(m.group(1)), m.group(2)))
    return hs


def spec_sections(md: str) -> set[str]:
    """Section numbers of the numbered headings ("## 4. ...", "### 4.3 ...")."""
    out = set()
    for _level, text in _headings(md):
        m = re.match(rf"^({_NUM})\.?\s", text)
        if m:
            out.add(m.group(1))
    return out


def unresolved_citations(root: Path, files: list[Path], sections: set[str]) -> list[str]:
    bad = []
    for path in files:
        text = _read_text(path)
        if text is None:
            continue
        for num, line, raw in citations(text):
            if num not in sections:
                bad.append(f"{path.relative_to(root)}:{line}: '{raw}' (no §{num} in {SPEC})")
    return bad


# ---- files ----------------------------------------------------------------------------


def _read_text(path: Path) -> str | None:
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if b"\0" in data:
        return None  # binary
    return data.decode("utf-8", errors="replace")


def repo_files(root: Path) -> list[Path] | None:
    """Files git tracks plus new ones it does not ignore (None: not a git checkout)."""
    try:
        res = subprocess.run(["git", "-C", str(root), "ls-files", "-z", "--cached", "--others",
                              "--exclude-standard"], capture_output=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    names = sorted({n for n in res.stdout.decode("utf-8", "replace").split("\0") if n})
    return [root / n for n in names if (root / n).is_file()]


def citing_files(root: Path) -> list[Path]:
    files = repo_files(root)
    if files is None:  # e.g. an unpacked source archive: walk, skipping generated folders
        skip = {"__pycache__", "build", ".git", ".venv", "results"}
        files = [p for d in CITING_DIRS if (root / d).is_dir() for p in (root / d).rglob("*")
                 if p.is_file() and not skip & set(p.relative_to(root).parts)
                 and not any(part.endswith(".egg-info") for part in p.parts)]
        files += [root / f for f in CITING_FILES if (root / f).is_file()]
    keep = []
    for p in files:
        rel = p.relative_to(root).parts
        if rel[0] in CITING_DIRS or p.relative_to(root).as_posix() in CITING_FILES:
            keep.append(p)
    return sorted(set(keep))


def files_pointing_outside(root: Path, files: list[Path], exclude: tuple[Path, ...]) -> list[str]:
    bad = []
    for path in files:
        if path.resolve() in exclude:
            continue
        try:
            data = path.read_bytes()
        except OSError:
            continue
        hits: dict[int, list[str]] = {}
        for needle in OUTSIDE_SPEC:
            for m in re.finditer(re.escape(needle.encode()), data):
                hits.setdefault(data.count(b"\n", 0, m.start()) + 1, []).append(needle)
        for line, needles in sorted(hits.items()):
            bad.append(f"{path.relative_to(root)}:{line}: contains "
                       + ", ".join(f"'{n}'" for n in dict.fromkeys(needles)))
    return bad


# ---- Markdown links and GitHub anchors -------------------------------------------------


def github_slug(heading: str) -> str:
    """GitHub's anchor of a heading: the rendered text, lowercased, punctuation removed
    (letters, digits, '_', '-' and spaces kept), each space replaced by '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)      # links, images -> text
    text = re.sub(r"<[^>]+>", "", text)                               # inline HTML
    text = text.replace("`", "")
    text = re.sub(r"(\*\*|__|\*|~~)", "", text)                      # emphasis markers
    text = text.strip().lower()
    kept = []
    for ch in text:
        cat = unicodedata.category(ch)
        if ch in "-_ " or cat[0] in "LMN":
            kept.append(ch)
    return "".join(kept).replace(" ", "-")


def anchors(md: str) -> set[str]:
    """Every anchor GitHub generates for the headings of a Markdown text (duplicates get
    -1, -2, ...), plus explicit HTML ids/names."""
    seen: dict[str, int] = {}
    out = set()
    for _level, text in _headings(md):
        base = github_slug(text)
        n = seen.get(base, 0)
        out.add(base if n == 0 else f"{base}-{n}")
        seen[base] = n + 1
    out |= set(re.findall(r"<a\s+(?:name|id)=\"([^\"]+)\"", md))
    out |= set(re.findall(r"\sid=\"([^\"]+)\"", md))
    return out


_INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_REF_DEF = re.compile(r"^ {0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+\"[^\"]*\")?\s*$", re.M)


def links(md: str) -> list[tuple[int, str]]:
    """(line, target) of the inline links, images and reference definitions outside code."""
    text = _strip_fences(md)
    text = re.sub(r"`[^`\n]*`", lambda m: " " * len(m.group(0)), text)  # inline code
    out = []
    for rx in (_INLINE_LINK, _REF_DEF):
        for m in rx.finditer(text):
            out.append((text.count("\n", 0, m.start()) + 1, m.group(1)))
    return out


def broken_links(root: Path, md_files: list[Path]) -> list[str]:
    bad = []
    cache: dict[Path, set[str]] = {}
    for md in md_files:
        text = md.read_text(encoding="utf-8")
        for line, target in links(text):
            if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target):  # http:, https:, mailto:, ...
                continue
            where = f"{md.relative_to(root)}:{line}: link '{target}'"
            path_part, _, anchor = target.partition("#")
            path_part = unquote(path_part.split("?", 1)[0])
            dest = (md.parent / path_part).resolve() if path_part else md.resolve()
            try:
                dest.relative_to(root.resolve())
            except ValueError:
                bad.append(f"{where} leaves the repository")
                continue
            if not dest.exists():
                bad.append(f"{where}: no such file")
                continue
            if anchor and dest.suffix.lower() == ".md" and dest.is_file():
                if dest not in cache:
                    cache[dest] = anchors(dest.read_text(encoding="utf-8"))
                if unquote(anchor) not in cache[dest]:
                    bad.append(f"{where}: no heading with anchor '#{anchor}' in "
                               f"{dest.relative_to(root.resolve())}")
    return bad


def markdown_files(root: Path) -> list[Path]:
    files = [root / "README.md"] if (root / "README.md").is_file() else []
    return files + sorted((root / "docs").glob("*.md"))


# ---- the tests -------------------------------------------------------------------------


def test_spec_has_sections_1_to_11():
    text = (REPO / SPEC).read_text(encoding="utf-8")
    sections = spec_sections(text)
    missing = [str(n) for n in range(1, 12) if str(n) not in sections]
    assert not missing, f"{SPEC} lacks the numbered sections {', '.join(missing)}"
    top = [t for level, t in _headings(text) if level == 2 and re.match(r"^\d+\.\s", t)]
    numbers = [int(t.split(".")[0]) for t in top]
    assert numbers == sorted(numbers) and len(numbers) == len(set(numbers)), numbers


def test_every_spec_citation_resolves():
    sections = spec_sections((REPO / SPEC).read_text(encoding="utf-8"))
    files = citing_files(REPO)
    found = [c for p in files for c in citations(_read_text(p) or "")]
    assert len(found) > 50, "the citation scanner finds (almost) nothing: is it broken?"
    bad = unresolved_citations(REPO, files, sections)
    assert not bad, "citations without a heading in docs/spec.md:\n" + "\n".join(bad)


def test_no_file_points_to_a_specification_outside_the_repository():
    files = repo_files(REPO)
    if files is None:
        pytest.skip("not a git checkout")
    bad = files_pointing_outside(REPO, files, exclude=(THIS,))
    assert not bad, ("files pointing outside the repository (the specification is "
                     "docs/spec.md):\n" + "\n".join(bad))


def test_relative_markdown_links_resolve():
    md = markdown_files(REPO)
    assert (REPO / SPEC) in md
    bad = broken_links(REPO, md)
    assert not bad, "broken relative links:\n" + "\n".join(bad)


def test_anchor_rules():
    assert github_slug("10. Co-simulation contract") == "10-co-simulation-contract"
    assert github_slug("4.3 Step 3: dynamic matrix from the step response") == \
        "43-step-3-dynamic-matrix-from-the-step-response"
    assert github_slug("1. Vehicle (plant) model — 3-DOF horizontal plane (Ch. 2.2.3, eq. 2.10)") \
        == "1-vehicle-plant-model--3-dof-horizontal-plane-ch-223-eq-210"
    assert github_slug("The `QP` layer: **fast**") == "the-qp-layer-fast"
    assert anchors("# A\n## A\n```\n# not a heading\n```\n") == {"a", "a-1"}


def test_citation_forms():
    cite = "SPEC " + "§"   # built, so that this file itself cites nothing that does not exist
    assert [c[0] for c in citations(f"({cite}4–§5)")] == ["4", "5"]
    assert [c[0] for c in citations(f"{cite}4-6 and")] == ["4", "5", "6"]
    assert [c[0] for c in citations(f"{cite}4.1–4.3.")] == ["4.1", "4.2", "4.3"]
    assert [c[0] for c in citations(f"({cite}3, §7; docs)")] == ["3", "7"]
    assert [c[0] for c in citations(f"{cite}1. Then 20 runs")] == ["1"]
    assert [c[0] for c in citations(f"{cite}3, last bullet")] == ["3"]
    assert [c[0] for c in citations("SPEC.md " + "§1, default")] == ["1"]


def test_the_checkers_fail_on_planted_errors(tmp_path):
    """A temporary copy of the documentation with one error of each kind."""
    root = tmp_path / "repo"
    (root / "docs").mkdir(parents=True)
    (root / "src").mkdir()
    shutil.copy(REPO / SPEC, root / SPEC)
    (root / "src" / "mod.py").write_text(
        '"""Fine: ' + "SPEC " + "§4.3" + '. Bogus: ' + "SPEC " + "§99" + '."""\n', encoding="utf-8")
    (root / "README.md").write_text(
        "See [spec](docs/spec.md#10-co-simulation-contract), [gone](docs/nothere.md),\n"
        "[bad anchor](docs/spec.md#99-no-such-section), [web](https://example.org/x.md),\n"
        "[outside](../elsewhere.md) and `[code](not/a/link.md)`.\n"
        "The old text named " + "../" + "shared" + "/SPEC.md.\n", encoding="utf-8")
    sections = spec_sections((root / SPEC).read_text(encoding="utf-8"))
    files = [root / "src" / "mod.py", root / "README.md"]

    bad = unresolved_citations(root, files, sections)
    assert len(bad) == 1 and "§99" in bad[0] and bad[0].startswith("src/mod.py:1")

    bad = broken_links(root, [root / "README.md"])
    assert len(bad) == 3, bad
    assert any("nothere.md" in b for b in bad)
    assert any("99-no-such-section" in b for b in bad)
    assert any("leaves the repository" in b for b in bad)

    bad = files_pointing_outside(root, files + [root / SPEC], exclude=())
    assert len(bad) == 1 and bad[0].startswith("README.md:4")
