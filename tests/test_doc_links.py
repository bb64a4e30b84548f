"""Every relative link of the project's Markdown (README, docs/, models/, notebooks/) leads somewhere: to a
tracked file or folder of the repository, and to a heading of it when the link names one (GitHub's anchors).
No link leaves the repository."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"(?<!!)\[[^\]\n]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)


def markdown_files() -> list[Path]:
    names = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", "*.md"],
                           cwd=ROOT, capture_output=True, check=True).stdout.decode().split("\0")
    return sorted(ROOT / n for n in names if n and (ROOT / n).is_file())


def anchors(path: Path) -> set[str]:
    """GitHub's anchors of ``path``'s headings: lower case, punctuation dropped, spaces as hyphens."""
    out: set[str] = set()
    for line in FENCE.sub("", path.read_text(encoding="utf-8")).splitlines():
        if line.startswith("#"):
            title = line.lstrip("#").strip().lower()
            slug = re.sub(r"[^\w\- ]", "", title).replace(" ", "-")
            n, candidate = 1, slug
            while candidate in out:
                candidate, n = f"{slug}-{n}", n + 1
            out.add(candidate)
    return out


def broken_links(path: Path, root: Path = ROOT) -> list[str]:
    bad = []
    for target in LINK.findall(FENCE.sub("", path.read_text(encoding="utf-8"))):
        if re.match(r"[a-z]+:", target):  # https:, mailto: (the only links leaving the repository)
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if root not in dest.parents and dest != root:
            bad.append(f"{target} (outside the repository)")
        elif not dest.exists():
            bad.append(f"{target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{target} (no such heading)")
    return bad


def test_every_relative_markdown_link_resolves() -> None:
    files = markdown_files()
    assert ROOT / "README.md" in files and len(files) > 10
    bad = {str(p.relative_to(ROOT)): b for p in files if (b := broken_links(p))}
    assert not bad, f"broken links: {bad}"


def test_the_readme_links_its_results_and_keeps_the_quick_start() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "](docs/results.md)" in readme and "](docs/architecture.md)" in readme
    assert "make run    # set-up (venv, install, FMU build), then the main job" in readme
    assert "make test   # the same set-up, then the test suite" in readme


def test_anchors_follow_github(tmp_path: Path) -> None:
    page = tmp_path / "x.md"
    page.write_text("# A b\n## `make run`'s time\n## Gait symmetry: does it?\n```\n# not a heading\n```\n## A b\n"
                    "[ok](#a-b-1) [bad](#nope) [gone](y.md) [out](../../z.md)\n")
    assert anchors(page) == {"a-b", "make-runs-time", "gait-symmetry-does-it", "a-b-1"}
    assert [b.split()[0] for b in broken_links(page, tmp_path)] == ["#nope", "y.md", "../../z.md"]
