"""Check the relative links of Markdown files: every target exists inside the repository.

    python tests/check_links.py [FILE_OR_FOLDER ...]     (default: README.md and docs/)

Links are [text](target) and ![alt](target), reference definitions `[name]: target`, and HTML src/href
attributes. Web links (a scheme such as https:), mail links and pure #anchors are skipped; a target's own
#anchor is dropped before the check. Exit 1 with one line per broken link, 0 when there is none.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from urllib.parse import unquote

REPO = Path(__file__).resolve().parent.parent
INLINE = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.MULTILINE)
HTML = re.compile(r"""(?:src|href)\s*=\s*["']([^"']+)["']""")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)
CODE = re.compile(r"`[^`\n]*`")
SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


def targets(text: str) -> Iterator[str]:
    """The link targets of a Markdown text, code spans and fenced blocks left out."""
    text = CODE.sub("", FENCE.sub("", text))
    for pattern in (INLINE, REFERENCE, HTML):
        for match in pattern.finditer(text):
            yield match.group(1)


def broken(file: Path, root: Path = REPO) -> list[str]:
    """One message per relative link of `file` whose target is missing or lies outside `root`."""
    problems = []
    for target in targets(file.read_text(encoding="utf-8")):
        if SCHEME.match(target) or target.startswith("#"):
            continue
        path = unquote(target.split("#", 1)[0])
        resolved = (file.parent / path).resolve()
        if not resolved.is_relative_to(root.resolve()):
            problems.append(f"{file}: link {target!r} points outside the repository")
        elif not resolved.exists():
            problems.append(f"{file}: link {target!r}: no such file")
    return problems


def markdown_files(paths: Iterable[Path]) -> list[Path]:
    found = []
    for path in paths:
        found += sorted(path.rglob("*.md")) if path.is_dir() else [path]
    return found


def main(argv: list[str]) -> int:
    paths = [Path(a) for a in argv] or [REPO / "README.md", REPO / "docs"]
    problems = [p for f in markdown_files(paths) for p in broken(f)]
    for problem in problems:
        print(problem, file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
