"""The documentation site builds without a warning, and the README stays a front page.

`mkdocs build --strict` fails on a broken link, a missing snippet (the benchmark tables
that the pages include from `benchmarks/results/`), a notebook that cannot be rendered or
an API reference (`::: jaxsnake.name`) that does not resolve. The notebooks are rendered
from their stored outputs, never executed, so the build takes seconds.
"""

import importlib
import os
import pathlib
import re
import subprocess
import sys
import types

ROOT = pathlib.Path(__file__).resolve().parents[1]
README_MAX_BYTES = 10_240


def test_docs_build_strict(tmp_path):
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    site = tmp_path / "site"
    build = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert build.returncode == 0, f"mkdocs build --strict failed:\n{build.stderr}"
    # The pages the README links to, the notebooks and the API reference are all there.
    for page in ("getting-started", "notebooks/01_model_tour", "api/rollouts", "benchmarks"):
        assert (site / page / "index.html").is_file(), page


def test_readme_is_at_most_10_kib():
    size = (ROOT / "README.md").stat().st_size
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes, more than {README_MAX_BYTES}"


def _resolve(identifier):
    """The object an identifier names, from the longest prefix that is a module:
    `jaxsnake.dynamics` is the module, not the function the package re-exports under the
    same name."""
    parts = identifier.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ModuleNotFoundError:
            continue
        for attribute in parts[k:]:
            obj = getattr(obj, attribute)
        return obj
    raise ModuleNotFoundError(identifier)


def _documented_objects():
    """The objects that the API pages render: each `::: identifier` and the `members` listed
    under it."""
    objects = []
    for page in sorted((ROOT / "docs" / "api").glob("*.md")):
        for block in re.findall(r"^::: (\S+)\n((?:    .*\n)*)", page.read_text(), re.M):
            identifier, options = block
            members = re.findall(r"^        - (\w+)$", options, re.M)
            for name in [identifier] + [f"{identifier}.{m}" for m in members]:
                objects.append(_resolve(name))
    return objects


def test_api_reference_covers_the_public_names():
    """Every name that `jaxsnake/__init__.py` exports has its entry in the API reference."""
    jaxsnake = importlib.import_module("jaxsnake")
    documented = _documented_objects()
    public = [
        name
        for name in dir(jaxsnake)
        if not name.startswith("_") and not isinstance(getattr(jaxsnake, name), types.ModuleType)
    ]
    missing = [name for name in public if not any(getattr(jaxsnake, name) is d for d in documented)]
    assert not missing, f"not in docs/api/: {missing}"
