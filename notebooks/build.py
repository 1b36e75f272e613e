"""Build the example notebooks from their percent-format sources, and execute them.

Each notebook `NN_name.ipynb` is generated from `NN_name.py`, a plain Python file in
jupytext's percent format (`# %%` starts a code cell, `# %% [markdown]` a Markdown cell
written as comments). Edit the `.py` source, never the `.ipynb`.

Usage, from the repository root:

    python notebooks/build.py                # build and execute all of them at full size
    python notebooks/build.py 02_gait_maps   # only the notebooks named
    python notebooks/build.py --no-execute   # write them without outputs
    python notebooks/build.py --quick        # execute in quick mode (smaller problems)
    python notebooks/build.py --check        # do the saved notebooks match their sources?

Each notebook is executed by `nbclient` with the `python3` kernel, from this folder, and
saved with its outputs (written atomically); outputs that mention this machine's paths
are refused.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import sys
import tempfile
import time

import jupytext
import nbformat

HERE = pathlib.Path(__file__).resolve().parent
QUICK_VARIABLE = "JAXSNAKE_NOTEBOOK_QUICK"
SOURCE_FORMAT = "py:percent"
METADATA = {
    "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
    "language_info": {"name": "python"},
}


def source_paths() -> dict[str, pathlib.Path]:
    """The notebook sources in this folder, by notebook name: `NN_name.py`."""
    return {path.stem: path for path in sorted(HERE.glob("[0-9][0-9]_*.py"))}


def notebook_from_source(path: pathlib.Path) -> nbformat.NotebookNode:
    """The notebook, without outputs, that the percent-format source at `path` describes."""
    text = jupytext.read(path, fmt=SOURCE_FORMAT)
    notebook = nbformat.v4.new_notebook()
    for k, cell in enumerate(text.cells):
        if cell.cell_type == "markdown":
            new = nbformat.v4.new_markdown_cell(cell.source)
        else:
            new = nbformat.v4.new_code_cell(cell.source)
        new["id"] = f"cell-{k:02d}"  # stable ids keep rebuilt notebooks' diffs small
        notebook.cells.append(new)
    notebook.metadata = json.loads(json.dumps(METADATA))
    nbformat.validator.normalize(notebook)
    return notebook


def cell_sources(notebook) -> list[tuple[str, str, str]]:
    """What a notebook is made of, outputs aside: each cell's type, id and source."""
    return [(cell.cell_type, cell.get("id", ""), cell.source) for cell in notebook.cells]


def stale_notebooks(names) -> list[str]:
    """The named notebooks whose saved `.ipynb` is missing or differs from its source."""
    sources = source_paths()
    stale = []
    for name in names:
        saved = HERE / f"{name}.ipynb"
        built = notebook_from_source(sources[name])
        if not saved.exists() or cell_sources(nbformat.read(saved, as_version=4)) != (
            cell_sources(built)
        ):
            stale.append(name)
    return stale


def write_atomically(notebook, path: pathlib.Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            nbformat.write(notebook, handle)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's file is private; a notebook is not
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def execute(notebook, *, quick: bool, timeout: int = 600) -> float:
    """Execute `notebook` in place, from this folder, in quick mode or at full size.

    The kernel inherits this process's environment, with `JAXSNAKE_NOTEBOOK_QUICK` set to
    `1` or `0`. Returns the wall time in seconds.
    """
    from nbclient import NotebookClient

    env_before = os.environ.get(QUICK_VARIABLE)
    os.environ[QUICK_VARIABLE] = "1" if quick else "0"
    try:
        start = time.perf_counter()
        client = NotebookClient(
            notebook,
            timeout=timeout,
            kernel_name="python3",
            record_timing=False,
            resources={"metadata": {"path": str(HERE)}},
        )
        client.execute()
        return time.perf_counter() - start
    finally:
        if env_before is None:
            os.environ.pop(QUICK_VARIABLE, None)
        else:
            os.environ[QUICK_VARIABLE] = env_before


def output_text(output) -> str:
    """The text of a cell output: streams, plain-text and HTML data, tracebacks; not images."""
    parts = [output.get("text", ""), output.get("evalue", ""), *output.get("traceback", [])]
    for mime, data in output.get("data", {}).items():
        if not mime.startswith("image/"):
            parts.append(data if isinstance(data, str) else json.dumps(data))
    return "\n".join(p if isinstance(p, str) else "".join(p) for p in parts)


def check_outputs(notebook, name: str) -> None:
    """Refuse to save outputs that carry this machine's paths."""
    places = {str(HERE.parent), os.path.expanduser("~"), tempfile.gettempdir()}
    pattern = re.compile("|".join(re.escape(p) for p in places if len(p) > 1))
    for k, cell in enumerate(notebook.cells):
        for output in cell.get("outputs", []):
            found = pattern.search(output_text(output))
            if found:
                raise RuntimeError(f"{name}, cell {k}: output mentions {found.group(0)!r}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebooks to build (default: all)")
    parser.add_argument("--no-execute", action="store_true", help="write without outputs")
    parser.add_argument("--quick", action="store_true", help="execute in quick mode")
    parser.add_argument(
        "--check", action="store_true", help="only check that the saved notebooks match"
    )
    args = parser.parse_args(argv)
    sources = source_paths()
    names = [name.removesuffix(".ipynb").removesuffix(".py") for name in args.names]
    for name in names:
        if name not in sources:
            parser.error(f"unknown notebook {name!r}; choose from {', '.join(sources)}")
    names = names or list(sources)
    if args.check:
        stale = stale_notebooks(names)
        for name in stale:
            print(f"{name}.ipynb does not match {name}.py: rebuild it", file=sys.stderr)
        return 1 if stale else 0
    for name in names:
        path = HERE / f"{name}.ipynb"
        notebook = notebook_from_source(sources[name])
        if args.no_execute:
            write_atomically(notebook, path)
            print(f"{path.name}: written")
            continue
        elapsed = execute(notebook, quick=args.quick)
        check_outputs(notebook, path.name)
        write_atomically(notebook, path)
        size = path.stat().st_size / 1e6
        print(f"{path.name}: executed in {elapsed:.1f} s, {size:.2f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
