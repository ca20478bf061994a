"""Every relative link of README.md and docs/*.md leads somewhere: the file exists, and so does the heading
an anchor names (GitHub's anchors: the heading lower-cased, punctuation dropped, spaces to hyphens)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

_FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
_CODE_SPAN = re.compile(r"(`+)(?!`).*?(?<!`)\1(?!`)", re.S)
_LINK = re.compile(r"\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$", re.M)


def _prose(text):
    """The text without fenced code blocks and code spans (a link inside either is not a link)."""
    text = _FENCE.sub("", text)
    return _CODE_SPAN.sub("code", text)


def links(text):
    return _LINK.findall(_prose(text))


def slug(heading):
    """GitHub's anchor of a heading."""
    text = re.sub(r"`([^`]*)`", r"\1", heading)  # code spans keep their text
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)  # links keep their text
    text = text.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(text):
    seen, out = {}, set()
    for _, heading in _HEADING.findall(_FENCE.sub("", text)):
        base = slug(heading)
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def broken_links(path):
    """(target, reason) for every relative link of a Markdown file that leads nowhere."""
    broken = []
    for target in links(path.read_text()):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.exists():
            broken.append((target, f"no file {dest}"))
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest.read_text()):
            broken.append((target, f"no heading with anchor #{anchor} in {dest.name}"))
    return broken


def test_the_slug_is_github_s():
    assert slug("The command line: `valve-emulators`") == "the-command-line-valve-emulators"
    assert slug("Without the inverse crime: `valve-emulators gap benchmark --perturbed`") == (
        "without-the-inverse-crime-valve-emulators-gap-benchmark---perturbed")
    assert slug("Re-measured 2026-12-17 (after the GC and output-thread changes)") == (
        "re-measured-2026-12-17-after-the-gc-and-output-thread-changes")
    assert anchors("# A\n## A\n```\n# B\n```\n") == {"a", "a-1"}


def test_a_broken_link_or_anchor_is_found(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "there.md").write_text("# There\n\n## A section\n")
    page = tmp_path / "README.md"
    page.write_text("[ok](docs/there.md#a-section) [gone](docs/missing.md) [bad](docs/there.md#no-such)\n"
                    "[self](#nowhere) `[code](docs/missing.md)` [web](https://example.org/x)\n"
                    "```\n[fenced](docs/missing.md)\n```\n")
    assert [target for target, _ in broken_links(page)] == ["docs/missing.md", "docs/there.md#no-such", "#nowhere"]


def test_the_docs_are_found():
    names = {p.name for p in DOCS}
    assert {"README.md", "nodes.md", "can.md", "realtime.md", "validation.md", "gap.md"} <= names


def test_the_readme_links_every_doc():
    linked = {target.partition("#")[0] for target in links((ROOT / "README.md").read_text())}
    assert {f"docs/{p.name}" for p in DOCS if p.parent == ROOT / "docs"} <= linked


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(path):
    assert broken_links(path) == []
