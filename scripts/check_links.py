"""Checks the repository's Markdown links, and that no data file in docs/ is orphaned.

    python scripts/check_links.py          # exit 1 on any broken link or orphan (a test runs this)

1. Every relative link and image in every Markdown file (README.md, docs/*.md, and every other
   tracked .md, the data folders' reports included) must name a file or folder that exists in
   the repository; a `#heading` anchor into a Markdown file must name one of its headings
   (GitHub's slugs). Links with a scheme (https:, mailto:) are not fetched.
2. Every file under docs/data/ and docs/figures/ must be reached from a page: linked itself, or
   inside a linked folder, or linked from a reached report inside those folders. A link to
   docs/data/ or to a topic folder right under it (docs/data/distill/) reaches nothing, and
   neither does a folder link from inside docs/data/ (the index there links the topics): else
   one index would make every file "reached", where each run must be linked by the page that
   cites it.

In a git checkout the files are the tracked ones plus the untracked ones git does not ignore
(so a link to an ignored build output fails here as it would on a clean clone); elsewhere
every file under the root but hidden and build folders. Standard library only.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from urllib.parse import unquote

REPO = Path(__file__).resolve().parents[1]
#: Folders whose every file must be reached by a link (repository-relative, POSIX).
DATA_ROOTS = ("docs/data", "docs/figures")
#: Folders never walked outside git (build outputs, environments, caches).
SKIPPED_DIRS = {"target", "node_modules", "__pycache__", "venv"}

FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})")
# [text](target "title") or ![alt](target); the text may hold one level of brackets and wrap.
INLINE_LINK = re.compile(
    r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]"
    r"\(\s*(<[^>\n]*>|[^\s()]*(?:\([^\s()]*\)[^\s()]*)*)"
    r"(?:\s+(?:\"[^\"]*\"|'[^']*'|\([^)]*\)))?\s*\)"
)
REFERENCE_DEF = re.compile(r"^ {0,3}\[[^\]]+\]:[ \t]*(<[^>]*>|\S+)")
HTML_LINK = re.compile(r"<(?:a|img)\b[^>]*?\s(?:href|src)\s*=\s*[\"']([^\"']+)[\"']", re.IGNORECASE)
HTML_ANCHOR = re.compile(r"<a\b[^>]*?\s(?:name|id)\s*=\s*[\"']([^\"']+)[\"']", re.IGNORECASE)
SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:|^//")
ATX_HEADING = re.compile(r"^ {0,3}(#{1,6})[ \t]+(.*?)(?:[ \t]+#+)?[ \t]*$")
SETEXT_UNDERLINE = re.compile(r"^ {0,3}(=+|-+)[ \t]*$")


@dataclass
class Problem:
    file: str
    line: int
    target: str
    reason: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: broken link '{self.target}' ({self.reason})"


@dataclass
class Report:
    broken: list[Problem] = field(default_factory=list)
    orphans: list[str] = field(default_factory=list)
    links: int = 0
    markdown_files: int = 0
    data_files: int = 0

    @property
    def ok(self) -> bool:
        return not self.broken and not self.orphans


def repository_files(root: Path) -> set[str]:
    """The repository's files (relative POSIX paths) that exist on disk."""
    try:
        top = subprocess.run(["git", "-C", str(root), "rev-parse", "--show-toplevel"],
                             capture_output=True, text=True, check=True).stdout.strip()
        in_git = Path(top).resolve() == root.resolve()
    except (OSError, subprocess.CalledProcessError):
        in_git = False
    if in_git:
        listed = subprocess.run(["git", "-C", str(root), "ls-files", "-z", "--cached", "--others",
                                 "--exclude-standard"], capture_output=True, check=True).stdout
        names = {n for n in listed.decode("utf-8").split("\0") if n}
        # A file deleted (or moved) in the work tree but still in the index is gone.
        return {n for n in names if (root / n).is_file()}
    files = set()
    for folder, dirs, names in os.walk(root):
        dirs[:] = [d for d in dirs if not d.startswith(".") and d not in SKIPPED_DIRS]
        for name in names:
            files.add((Path(folder) / name).relative_to(root).as_posix())
    return files


def folders_of(files: set[str]) -> set[str]:
    folders = {""}
    for f in files:
        for parent in PurePosixPath(f).parents:
            folders.add(parent.as_posix() if str(parent) != "." else "")
    return folders


def blank_fences(text: str) -> str:
    """The text with fenced code blocks replaced by spaces (newlines and offsets kept)."""
    out, fence = [], None
    for line in text.splitlines(keepends=True):
        m = FENCE.match(line)
        if fence is None and m:
            fence = m.group(1)
            out.append(re.sub(r"[^\n]", " ", line))
        elif fence is not None:
            if m and m.group(1)[0] == fence[0] and len(m.group(1)) >= len(fence) and not line.strip(" \n`~"):
                fence = None
            out.append(re.sub(r"[^\n]", " ", line))
        else:
            out.append(line)
    return "".join(out)


def blank_code(text: str) -> str:
    """The text with fenced code blocks and inline code spans replaced by spaces (newlines and
    offsets kept), so that links inside code are not links."""
    text = blank_fences(text)

    def spaces(m: re.Match) -> str:
        return re.sub(r"[^\n]", " ", m.group(0))

    # A code span: a run of backticks, then anything up to the same run within the paragraph
    # (CommonMark); an unmatched backtick stays text.
    return re.sub(r"(`+)(?!`)(?:(?!\n[ \t]*\n)[\s\S])*?(?<!`)\1(?!`)", spaces, text)


def links_in(text: str) -> list[tuple[int, str]]:
    """(line, target) of every link, image, reference definition and HTML href/src."""
    text = blank_code(text)
    found = []
    for pattern in (INLINE_LINK, HTML_LINK):
        for m in pattern.finditer(text):
            found.append((text.count("\n", 0, m.start(1)) + 1, m.group(1).strip()))
    # A reference definition cannot interrupt a paragraph: it follows a blank line or another one.
    after_break = True
    for number, line in enumerate(text.splitlines(), 1):
        m = REFERENCE_DEF.match(line)
        if m and after_break:
            found.append((number, m.group(1)))
        after_break = not line.strip() or bool(m and after_break)
    return sorted((n, t[1:-1] if t.startswith("<") and t.endswith(">") else t) for n, t in found)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: its rendered text, lower case, punctuation dropped,
    spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # links and images: their text
    text = re.sub(r"<[^>]+>", "", text).replace("*", "")
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def anchors_in(text: str) -> set[str]:
    lines = blank_fences(text).splitlines()  # a heading's code spans are part of its text
    seen: dict[str, int] = {}
    anchors = set(HTML_ANCHOR.findall(text))
    for i, line in enumerate(lines):
        m = ATX_HEADING.match(line)
        title = m.group(2) if m else None
        if title is None and i > 0 and SETEXT_UNDERLINE.match(line) and lines[i - 1].strip() \
                and not lines[i - 1].lstrip().startswith(("|", "-", "*", ">", "#")):
            title = lines[i - 1].strip()
        if title is None:
            continue
        base = slug(title)
        n = seen.get(base, 0)
        seen[base] = n + 1
        anchors.add(base if n == 0 else f"{base}-{n}")
    return anchors


def resolve(source: str, path: str) -> str | None:
    """The repository-relative path a link names, or None if it leaves the repository."""
    joined = path.lstrip("/") if path.startswith("/") else str(PurePosixPath(source).parent / path)
    normal = os.path.normpath(joined).replace(os.sep, "/")
    if normal == ".":
        return ""
    if normal == ".." or normal.startswith("../"):
        return None
    return normal


def under(path: str, folder: str) -> bool:
    return folder == "" or path == folder or path.startswith(folder + "/")


def index_folder(path: str, data_roots: tuple[str, ...]) -> bool:
    """A data root, or a topic folder right under one."""
    return any(path == r or str(PurePosixPath(path).parent) == r for r in data_roots)


def check(root: Path, data_roots: tuple[str, ...] = DATA_ROOTS) -> Report:
    files = repository_files(root)
    folders = folders_of(files)
    markdown = sorted(f for f in files if f.lower().endswith(".md"))
    texts = {f: (root / f).read_text(encoding="utf-8", errors="replace") for f in markdown}
    anchor_cache: dict[str, set[str]] = {}
    report = Report(markdown_files=len(markdown))
    targets: dict[str, list[str]] = {}  # source file -> the paths it links (resolved, existing)

    for source in markdown:
        targets[source] = []
        for line, target in links_in(texts[source]):
            if not target or SCHEME.match(target):
                continue
            report.links += 1
            path, _, anchor = target.partition("#")
            resolved = resolve(source, unquote(path)) if path else source
            if resolved is None:
                report.broken.append(Problem(source, line, target, "outside the repository"))
                continue
            if resolved not in files and resolved not in folders:
                report.broken.append(Problem(source, line, target, "no such file or folder"))
                continue
            targets[source].append(resolved)
            if anchor and resolved in texts:
                if resolved not in anchor_cache:
                    anchor_cache[resolved] = anchors_in(texts[resolved])
                if unquote(anchor).lower() not in anchor_cache[resolved]:
                    report.broken.append(Problem(source, line, target, f"no heading #{anchor} in {resolved}"))

    # Reachability: from every page outside the data folders, through the links of the
    # reports they reach inside them.
    data = {f for f in files if any(under(f, r) for r in data_roots)}
    report.data_files = len(data)
    reached: set[str] = set()
    queue = [f for f in markdown if f not in data]
    done: set[str] = set()
    while queue:
        source = queue.pop()
        if source in done:
            continue
        done.add(source)
        inside = source in data
        for path in targets.get(source, []):
            if not any(under(path, r) for r in data_roots):
                continue  # pages are roots already
            if path not in files and (inside or index_folder(path, data_roots)):
                continue  # see the module's docstring, point 2
            newly = {f for f in data if under(f, path)} - reached
            reached |= newly
            queue.extend(f for f in newly if f in texts)
    orphans = data - reached
    # Name the topmost folder all of whose files are orphans, not each file in it.
    named = set()
    for f in sorted(orphans):
        top = f
        for parent in PurePosixPath(f).parents:
            p = parent.as_posix()
            if p in data_roots or not any(under(p, r) for r in data_roots):
                break
            if all(g in orphans for g in data if under(g, p)):
                top = p + "/"
        named.add(top)
    report.orphans = sorted(named)
    return report


def main(argv: list[str] | None = None) -> int:
    root = Path(argv[0]).resolve() if argv else REPO
    report = check(root)
    for problem in report.broken:
        print(problem)
    for orphan in report.orphans:
        print(f"{orphan}: orphan: no page links it, nor a run folder above it")
    if not report.ok:
        print(f"{len(report.broken)} broken link(s), {len(report.orphans)} orphan(s)", file=sys.stderr)
        return 1
    print(f"{report.links} links in {report.markdown_files} Markdown files resolve; "
          f"{report.data_files} files under {', '.join(DATA_ROOTS)} are all linked")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
