"""MkDocs hooks of the jaxsnake site (`hooks:` in mkdocs.yml).

Some of the site's content lives outside `docs/`, where the rest of the repository uses
it: the example notebooks in `notebooks/` (stored with their outputs, which mkdocs-jupyter
renders without executing them) and the plots that the benchmark scripts write to
`benchmarks/results/`. `on_files` adds them to the site at their repository paths
(`notebooks/01_model_tour.ipynb` becomes the page `notebooks/01_model_tour/`), and
`on_page_markdown` points the links that the pages of `docs/` write to them as paths in the
repository (`../notebooks/01_model_tour.ipynb`, which works wherever the Markdown is read on
its own) to their place in the site. It also writes the generated tables in place of
their markers: `<!-- solver-rules -->` and `<!-- support-matrix -->` become the solver
rules and the support matrix of `jaxsnake._solver_rules` (written by
`jaxsnake._solver_docs`), the tables that the library itself reads, so the page cannot
drift from the code.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

# Repository files outside docs/ that the site shows, at the same paths within the site.
EXTERNAL = ("notebooks/*.ipynb", "benchmarks/results/*.png")

# A Markdown link or image target: `](target)` or `](target "title")`.
_LINK = re.compile(r"\]\((?P<target>[^)\s#]+)(?P<rest>[^)]*)\)")

_external: set[str] = set()  # the repository paths added by `on_files`


def _root(config) -> Path:
    return Path(config.config_file_path).resolve().parent


# Before mkdocs-jupyter's `on_files` (default priority 0), which turns the .ipynb files it
# finds into pages.
@event_priority(100)
def on_files(files, config):
    root = _root(config)
    _external.clear()
    for pattern in EXTERNAL:
        for path in sorted(root.glob(pattern)):
            # A file read from the repository root rather than from docs/ (mkdocs-jupyter
            # needs a real source file, not a generated one, to render a notebook).
            uri = path.relative_to(root).as_posix()
            _external.add(uri)
            files.append(File(uri, str(root), config.site_dir, config.use_directory_urls))
    return files


def _generated_tables() -> dict[str, str]:
    from jaxsnake import _solver_docs

    return {
        "<!-- solver-rules -->": _solver_docs.rules_table(),
        "<!-- support-matrix -->": _solver_docs.support_matrix(),
    }


def on_page_markdown(markdown, page, config, files):
    if "<!-- " in markdown:
        for marker, table in _generated_tables().items():
            markdown = markdown.replace(marker, table)
    root = _root(config)
    docs = Path(config.docs_dir).resolve().relative_to(root).as_posix()
    page_dir = posixpath.dirname(page.file.src_uri)

    def relink(match):
        target = match.group("target")
        if "://" in target:
            return match.group(0)
        uri = posixpath.normpath(posixpath.join(docs, page_dir, target))
        if uri not in _external:
            return match.group(0)
        relative = posixpath.relpath(uri, page_dir or ".")
        return f"]({relative}{match.group('rest')})"

    return _LINK.sub(relink, markdown)
