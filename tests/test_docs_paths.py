"""Contract: every repository path that README.md and docs/*.md name in backticks exists.

A span in backticks (outside fenced code blocks) is taken as a path when it has no spaces and either
contains a '/' (and ends in '/', ends in a known extension, or starts at an entry of the repository's
root) or is a bare file name with a known extension.  A path with a '/' is read from the repository's
root (``tests/reference.py``, not ``reference.py`` under tests/); a bare file name must be a file somewhere
in the repository.  ``path::name`` must also define ``name``; ``{a,b}`` is expanded.  Not paths: URLs,
globs, ``<placeholders>``, the user's home, the run outputs under out/ and the user's own files of the
examples.  Every doc present is read, so a doc added later is checked too.  docs/tests.md must also name
every test file.
"""

from __future__ import annotations

import itertools
import os
import re

import pytest
from helpers import ROOT

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
EXTENSIONS = (".py", ".md", ".toml", ".c", ".h", ".json", ".casadi", ".js", ".txt", ".cfg", ".png", ".npz",
              ".csv", ".gif", ".mp4", ".html", ".parquet", ".so", ".ini", ".yml", ".yaml")
NOT_IN_THE_REPOSITORY = {
    "my.toml", "run.npz", "lin.npz", "run.gif", "run.html", "run.csv",  # the user's own files in the examples
    "cable_tensions.png",  # a figure cablesus simulate --plots writes
    "tools.casadi",  # a key of generated/manifest.json
}
SKIP_DIRS = {".git", ".venv", "build", "out", "__pycache__", "node_modules", ".pytest_cache", ".ruff_cache"}
TOP = {p.name for p in ROOT.iterdir()}


def _repo_file_names() -> set[str]:
    names = set()
    for folder, dirs, files in os.walk(ROOT):
        dirs[:] = [d for d in dirs if d not in SKIP_DIRS and not d.endswith(".egg-info")]
        names.update(files)
    return names


def _spans(text: str) -> list[str]:
    text = re.sub(r"^\s*```.*?^\s*```", "", text, flags=re.S | re.M)  # fenced blocks are commands, not names
    return re.findall(r"`([^`\n]+)`", text)


def _expand(token: str) -> list[str]:
    parts = re.split(r"\{([^{}]*)\}", token)
    choices = [[p] if i % 2 == 0 else p.split(",") for i, p in enumerate(parts)]
    return ["".join(c) for c in itertools.product(*choices)]


def _is_path(token: str) -> bool:
    if any(c.isspace() for c in token) or "://" in token or any(c in token for c in "*<>$~"):
        return False
    if token.startswith(("out/", "OUT/", ".venv/", "./out/")):
        return False  # run outputs and the local environment, not part of a clone
    if "/" in token:
        return token.endswith("/") or token.endswith(EXTENSIONS) or token.split("/")[0] in TOP
    return token.endswith(EXTENSIONS) and token.count(".") >= 1 and not token.startswith(".") \
        and token not in NOT_IN_THE_REPOSITORY


def missing_paths(text: str, file_names: set[str]) -> list[str]:
    """The path-like spans of a Markdown text that name nothing in the repository."""
    missing = []
    for span in _spans(text):
        token, _, name = span.partition("::")
        token = re.sub(r":\d+$", "", token)  # file.py:12
        for path in _expand(token):
            if not _is_path(path):
                continue
            if "/" in path:
                target = ROOT / path
                ok = target.is_dir() if path.endswith("/") else target.exists()
            else:
                ok = path in file_names
                target = None
            if ok and name and target is not None and target.is_file():
                name = re.split(r"[\[(\s:]", name)[0]  # test_x[case] or test_x (...)
                ok = re.search(rf"^\s*(def|class) {re.escape(name)}\b", target.read_text(), re.M) is not None
            if not ok:
                missing.append(span)
    return missing


@pytest.fixture(scope="module")
def file_names() -> set[str]:
    return _repo_file_names()


@pytest.mark.parametrize("doc", DOCS, ids=[str(d.relative_to(ROOT)) for d in DOCS])
def test_every_path_named_exists(doc, file_names):
    missing = missing_paths(doc.read_text(), file_names)
    assert not missing, f"{doc.relative_to(ROOT)} names what the repository does not hold: {sorted(set(missing))}"


def test_the_check_fails_on_a_missing_path(file_names):
    """The check itself: paths that do not exist are reported, ones that do are not, non-paths are skipped."""
    text = ("`derive/integrator.py` `generated/c/cablesus_generated.c` `integrator.py` `docs/nothing/` "
            "`generated/c/cablesus_generated.h` `tests/reference.py` `reference.py` `generated/c/cablesus_plant.{c,h}` "
            "`tests/test_integrate.py::test_no_such_test` `tests/test_docs_paths.py::test_every_path_named_exists` "
            "`m/s` `out/paper.npz` `<name>.casadi` `OUT/runs/part-*.parquet` `https://example.org/a.md` "
            "`cablesus simulate --out run.npz` `my.toml`\n```sh\ncat derive/fenced_only.py\n```\n")
    assert missing_paths(text, file_names) == ["derive/integrator.py", "generated/c/cablesus_generated.c",
                                               "integrator.py", "docs/nothing/",
                                               "tests/test_integrate.py::test_no_such_test"]


def test_tests_md_names_every_test_file():
    named = set(re.findall(r"`(test_\w+\.py)", (ROOT / "docs" / "tests.md").read_text()))
    files = {p.name for p in (ROOT / "tests").glob("test_*.py")}
    assert not files - named, f"docs/tests.md does not describe {sorted(files - named)}"
