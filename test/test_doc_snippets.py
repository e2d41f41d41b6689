"""Every Python snippet in README.md and doc/ runs as written (issue 28, item 2): each block alone,
in a fresh namespace, in a scratch folder (what it writes stays there). A snippet that needs a name
it does not define fails here, as it would for a user pasting it."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "doc").glob("*.md"))]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
SNIPPETS = [(doc, k, code) for doc in DOCS for k, code in enumerate(BLOCK.findall(doc.read_text()))]


def test_the_docs_have_python_snippets():
    assert len(SNIPPETS) >= 2, [str(d) for d, _, _ in SNIPPETS]  # this test reads them (the pattern matches)


@pytest.mark.parametrize("doc, index, code", SNIPPETS, ids=[f"{d.name}#{k}" for d, k, _ in SNIPPETS])
def test_a_python_snippet_runs_as_written(doc, index, code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"{doc.relative_to(ROOT)} python block {index}", "exec"), {"__name__": "__doc_snippet__"})
