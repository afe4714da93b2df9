"""The README and the pages under docs/: every relative link and image names a file that exists
and, with a `#anchor`, a heading of that page; the README stays a first screen and links every
page, and the settings reference matches the settings (that one imports the package, not
TensorFlow)."""
import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = [README, *sorted(DOCS.glob("*.md"))]
README_MAX_LINES = 250

FENCE = re.compile(r"^ {0,3}(```|~~~).*?^ {0,3}\1[^\n]*$", re.M | re.S)
CODE_SPAN = re.compile(r"(`+)(?!`).+?(?<!`)\1(?!`)", re.S)
COMMENT = re.compile(r"<!--.*?-->", re.S)
LINK = re.compile(r"!?\[((?:[^\[\]]|\[[^\[\]]*\])*)\]\(\s*<?([^()\s<>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^ {0,3}(#{1,6})[ \t]+(.+?)[ \t#]*$", re.M)


def prose_keeping_lines(text):
    """The text outside code blocks, code spans and comments (where a `[x](y)` is no link),
    each removed stretch replaced by as many newlines, so that line numbers hold."""
    for pattern in (FENCE, COMMENT, CODE_SPAN):
        text = pattern.sub(lambda m: "\n" * m.group(0).count("\n") or " ", text)
    return text


def links(page):
    """(target, line) of every link and image of `page`, in order."""
    text = prose_keeping_lines(page.read_text(encoding="utf-8"))
    found = []
    for match in LINK.finditer(text):
        line = text.count("\n", 0, match.start()) + 1
        found.append((match.group(2), line))
    return found


def slug(heading):
    """GitHub's anchor for a heading: its text without markup, lowercased, punctuation but '-'
    and '_' dropped, each space a '-'."""
    parts = re.split(r"(`+[^`]*`+)", heading)  # code spans keep their text, `<env>` included
    text = "".join(part.strip("`") if part.startswith("`") else
                   re.sub(r"<[^>]+>", "", re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", part))
                   for part in parts)
    text = re.sub(r"[^\w\- ]", "", text.lower())
    return text.replace(" ", "-")


def anchors(page):
    """Every anchor `page`'s headings give, repeated ones numbered as GitHub does (-1, -2)."""
    seen, found = {}, set()
    for match in HEADING.finditer(FENCE.sub("", page.read_text(encoding="utf-8"))):
        base = slug(match.group(2))
        count = seen.get(base, 0)
        seen[base] = count + 1
        found.add(base if count == 0 else f"{base}-{count}")
    return found


def is_external(target):
    return re.match(r"(https?:|mailto:)", target, re.I) is not None


def problems(page):
    """One line per broken link of `page`: where it is, the link, what is missing."""
    out = []
    name = page.relative_to(ROOT)
    for target, line in links(page):
        if is_external(target):
            continue
        path, _, anchor = target.partition("#")
        file = (page.parent / unquote(path)).resolve() if path else page
        if not file.exists():
            shown = file.relative_to(ROOT) if file.is_relative_to(ROOT) else file
            out.append(f"{name}:{line}: ({target}): no file {shown}")
        elif anchor and file.suffix == ".md" and unquote(anchor) not in anchors(file):
            out.append(f"{name}:{line}: ({target}): {file.relative_to(ROOT)} has no heading "
                       f"whose anchor is #{unquote(anchor)}")
    return out


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_links_resolve(page):
    found = problems(page)
    assert not found, (f"{len(found)} broken link(s) in {page.relative_to(ROOT)}:\n"
                       + "\n".join(found))


def test_readme_is_a_first_screen():
    count = len(README.read_text(encoding="utf-8").splitlines())
    assert count <= README_MAX_LINES, (
        f"README.md has {count} lines, more than {README_MAX_LINES}: move the detail to docs/")


def test_readme_links_every_page():
    linked = {(README.parent / target.partition("#")[0]).resolve()
              for target, _ in links(README) if not is_external(target)}
    missing = [str(p.relative_to(ROOT)) for p in PAGES[1:] if p.resolve() not in linked]
    assert not missing, f"README.md links no {', '.join(missing)} (add each to 'Where to read on')"


def test_the_checks_see_links_and_headings():
    """The parsers themselves: a link in prose is found, one in code is not, and a heading's
    anchor is GitHub's."""
    assert slug("Atari 100k (`--config atari100k`)") == "atari-100k---config-atari100k"
    assert slug("Towards solving it: `car_racing_fast` (issue 15: not solved)") == \
        "towards-solving-it-car_racing_fast-issue-15-not-solved"
    assert slug("Classic-control results (100 test episodes, ε 0)") == \
        "classic-control-results-100-test-episodes-ε-0"
    assert slug("What a run writes (`checkpoints/<env>-<time>/`, table 4.3)") == \
        "what-a-run-writes-checkpointsenv-time-table-43"
    assert slug("A [linked](x.md) <b>bold</b> heading") == "a-linked-bold-heading"
    text = "see [a](a.md#x) and ![b](b.png)\n`[c](c.md)`\n```\n[d](d.md)\n```\n<!-- [e](e.md) -->"
    assert [m.group(2) for m in LINK.finditer(prose_keeping_lines(text))] == ["a.md#x", "b.png"]


def test_the_settings_page_matches_the_code():
    """docs/settings.md is what docs/make_settings.py makes from the settings' metadata now: a
    setting added, renamed or redescribed without remaking the page fails here."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_settings", DOCS / "make_settings.py")
    maker = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(maker)
    assert (DOCS / "settings.md").read_text(encoding="utf-8") == maker.page(), \
        "docs/settings.md is out of date: run python docs/make_settings.py"
