#!/usr/bin/env python3
"""Check that every relative link in README.md and docs/*.md resolves.

A link is `[text](target)` outside fenced code blocks and inline code. Links with a
scheme (https:, mailto:) are not followed. A target's path, relative to the file that
holds it, must exist; a `#fragment` into a Markdown file (or into the file itself) must
name one of its headings, by GitHub's rule (lower case, punctuation other than `-` and
`_` dropped, spaces to `-`, repeated headings numbered `-1`, `-2`, ...), or an
`<a id="...">`/`<a name="...">` in it.

Run from anywhere: `python3 docs/check_links.py`; exit status 0 when every link
resolves, 1 otherwise, with one line per broken link (file:line: target: why).
Standard library only.
"""

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LINK = re.compile(r"(?<!!)\[(?:[^\[\]]|\[[^\]]*\])*\]\(([^()\s]*(?:\([^()]*\)[^()\s]*)*)(?:\s+\"[^\"]*\")?\)")
IMAGE = re.compile(r"!\[[^\]]*\]\(([^()\s]+)\)")
ANCHOR = re.compile(r"<a\s+(?:id|name)=\"([^\"]+)\"")


def strip_code(line):
    """The line with inline code spans removed."""
    return re.sub(r"`+[^`]*`+", "", line)


def lines_outside_code(text):
    """(line number, line) of every line outside fenced code blocks."""
    fence = None
    for n, line in enumerate(text.split("\n"), 1):
        s = line.lstrip()
        if fence is None and (s.startswith("```") or s.startswith("~~~")):
            fence = s[:3]
            continue
        if fence is not None:
            if s.startswith(fence):
                fence = None
            continue
        yield n, line


def slug(heading):
    """GitHub's anchor for a heading's text."""
    h = heading.strip().lower()
    h = re.sub(r"`", "", h)
    h = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", h)  # a link in a heading keeps its text
    h = re.sub(r"[^\w\- ]", "", h)
    return h.replace(" ", "-")


def anchors(path, cache={}):
    if path not in cache:
        found, seen = set(), {}
        text = path.read_text(encoding="utf-8")
        for _, line in lines_outside_code(text):
            m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
            if m:
                s = slug(m.group(1))
                k = seen.get(s, 0)
                seen[s] = k + 1
                found.add(s if k == 0 else f"{s}-{k}")
            found.update(ANCHOR.findall(line))
        cache[path] = found
    return cache[path]


def check(path):
    bad = []
    text = path.read_text(encoding="utf-8")
    for n, line in lines_outside_code(text):
        line = strip_code(line)
        for m in list(LINK.finditer(line)) + list(IMAGE.finditer(line)):
            target = m.group(1)
            if not target or re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target):
                continue
            file_part, _, frag = target.partition("#")
            dest = path if not file_part else (path.parent / file_part).resolve()
            where = f"{path.relative_to(ROOT)}:{n}: {target}"
            if not dest.exists():
                bad.append(f"{where}: no such file")
            elif frag and dest.suffix == ".md" and frag not in anchors(dest):
                bad.append(f"{where}: no heading or anchor #{frag} in {dest.relative_to(ROOT)}")
    return bad


def main():
    files = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
    bad, count = [], 0
    for f in files:
        bad += check(f)
        count += 1
    for b in bad:
        print(b)
    print(f"{count} files checked, {len(bad)} broken link(s)", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
