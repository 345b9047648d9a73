"""The README's two commands (the second is exactly what CI runs, ``.ci/run``) and what the docs and code cite."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_commands():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"```bash\n(.*?)```", text, re.S)
    assert block is not None, "README.md must start with a bash block of its two commands"
    return [line for line in block.group(1).splitlines() if line.strip()]


def test_the_readme_starts_with_the_install_and_run_and_the_test_commands():
    install_and_run, test = readme_commands()
    assert install_and_run.startswith("pip install -e . && mtfactors reproduce --preset quick")
    assert test.startswith('pip install -e ".[test]" && ')


def test_ci_runs_exactly_the_readme_test_command():
    lines = [line for line in (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
             if line.strip() and not line.startswith("#") and not line.startswith(("set ", "cd "))]
    assert lines == [readme_commands()[1]]


def test_the_docs_cite_only_what_is_in_the_repository():
    # relative links and paths in the docs point inside the repository (the paper is cited by its reference)
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = path.read_text(encoding="utf-8")
        assert "../shared" not in text, f"{path.name} cites a file outside the repository"
        for target in re.findall(r"\]\((?!https?:|#)([^)\s]+)\)", text):
            assert (path.parent / target.split("#")[0]).exists(), f"{path.name}: broken link {target}"


# A tracker item cited by number (the word "issue" or "issues", then a number, "#" allowed) or as "the" +
# "issue" (also its possessive) means nothing to a user, who cannot see the project's internal tracker: the
# text must state the goal or the result itself ("aim: under 20 ms per step").
TRACKER_CITATION = re.compile(r"\bissues?\s+#?\d+|\bthe\s+issue\b", re.IGNORECASE)


def user_facing_files():
    """The docs, and every Python file whose docstrings, comments and messages users read."""
    files = [ROOT / "README.md", ROOT / "CHANGELOG.md", ROOT / "pyproject.toml", ROOT / ".gitignore",
             *sorted((ROOT / "docs").glob("*.md"))]
    for folder in ("src", "benchmarks", "tests"):
        files += sorted((ROOT / folder).rglob("*.py"))
    return [path for path in files if path.exists()]


def test_nothing_cites_the_internal_issue_tracker():
    citations = []
    for path in user_facing_files():
        text = path.read_text(encoding="utf-8")
        for match in TRACKER_CITATION.finditer(text):
            line = text.count("\n", 0, match.start()) + 1
            citations.append(f"{path.relative_to(ROOT)}:{line}: {' '.join(match.group().split())!r}")
    if citations:
        pytest.fail("cites the internal tracker, which users cannot see; state the goal or result instead:\n  "
                    + "\n  ".join(citations), pytrace=False)


def test_the_readmes_preset_of_ones_own_resolves_to_the_paper_with_what_it_names(tmp_path):
    from mtfactors.experiments import resolve_config

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"```toml\n(.*?)```", text, re.S)
    assert block is not None, "README.md shows a preset of one's own"
    (tmp_path / "my.toml").write_text(block.group(1))
    config, paper = resolve_config(tmp_path / "my.toml"), resolve_config("paper")
    differ = {f"{section}.{key}" for section, table in config.items() if isinstance(table, dict)
              for key in table if table[key] != paper[section][key]}
    assert differ == {"grid.sizes", "grid.trials", "fitted_q.n_samples"} and config["name"] == "my-grid"
