"""The README: its Quickstart is what CI runs, and its links lead somewhere."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def quickstart_lines():
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"## Quickstart\s+```bash\n(.*?)```", readme, re.S)
    assert block, "README.md has no Quickstart code block"
    return [line for line in block.group(1).splitlines() if line.strip()]


def test_quickstart_has_exactly_two_command_lines():
    lines = quickstart_lines()
    assert len(lines) == 2, lines
    assert lines[0].endswith("jaxsnake demo")


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert quickstart_lines()[1] in ci


def test_readme_links_resolve():
    """Every relative link and image of the README (the site's pages under docs/, the demo
    GIF) names a file of the repository, so that it works where the README is read."""
    readme = (ROOT / "README.md").read_text()
    targets = re.findall(r"\]\(([^)\s]+)\)", readme) + re.findall(r'src="([^"]+)"', readme)
    relative = [t.split("#")[0] for t in targets if "://" not in t and not t.startswith("#")]
    assert relative, "README.md links to nothing in the repository"
    missing = [t for t in relative if not (ROOT / t).exists()]
    assert not missing, missing
