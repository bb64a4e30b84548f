"""The suite's own structure: every file with module- or class-scoped fixtures runs whole on one worker."""

from __future__ import annotations

import re
from pathlib import Path

from conftest import WHOLE_FILES

TESTS = Path(__file__).resolve().parent


def test_every_file_with_shared_fixtures_is_kept_whole():
    shared = {p.stem for p in TESTS.glob("test_*.py")
              if re.search(r"scope\s*=\s*[\"'](module|class)[\"']", p.read_text())}
    assert shared - {"test_suite_layout"} <= WHOLE_FILES, sorted(shared - WHOLE_FILES)
    assert WHOLE_FILES <= {p.stem for p in TESTS.glob("test_*.py")}  # no stale name
