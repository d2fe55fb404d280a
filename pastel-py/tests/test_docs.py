"""Every ```python block of docs/python.md runs, in order, in one namespace, from the
repository's root (the paths in the examples are the repository's); so does the README's."""

import re

from conftest import ROOT

DOC = ROOT / "docs" / "python.md"
README = ROOT / "README.md"


def blocks(page=DOC):
    return re.findall(r"^```python\n(.*?)^```", page.read_text(), flags=re.S | re.M)


def test_the_page_has_an_example_of_every_call():
    text = "\n".join(blocks())
    for call in ("pastel.parse(", ".robustness(", ".satisfied(", "pastel.Monitor(", ".push(",
                 ".push_many(", ".reset()", "pastel.Scenario(", "pastel.spec_tokens(",
                 "pastel.Planner(", ".act(", ".executed(", "pastel.rollout(", "SpecError"):
        assert call in text, call


def run(page, monkeypatch):
    monkeypatch.chdir(ROOT)
    namespace = {"__name__": "docs"}
    found = blocks(page)
    assert found, page
    for i, code in enumerate(found):
        exec(compile(code, f"{page.name} block {i + 1}", "exec"), namespace)


def test_every_example_runs(monkeypatch):
    run(DOC, monkeypatch)


def test_the_readme_example_runs(monkeypatch):
    run(README, monkeypatch)
