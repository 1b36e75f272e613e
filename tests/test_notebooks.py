"""The example notebooks build from their sources, run from top to bottom, and the saved
ones match their sources and carry their outputs.

Each notebook is built from its percent-format source `notebooks/NN_name.py` by
`notebooks/build.py` and executed by `nbclient` in quick mode (`JAXSNAKE_NOTEBOOK_QUICK=1`:
short horizons, coarse grids, few optimisation steps), all in one kernel, one after another,
each from a cleared namespace: a kernel of their own would import JAX again for each, and
compile again the programs they share (the pytest worker beside it keeps the other core
busy). A cell that raises fails the notebook's test, with the cell's traceback in the
message.
"""

from __future__ import annotations

import importlib.util
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import nbformat
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
CELL_TIMEOUT = 300  # s, per cell
MAX_SIZE = 1.5e6  # bytes, per saved notebook


def _load_build():
    spec = importlib.util.spec_from_file_location("notebook_build", NOTEBOOK_DIR / "build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


build = _load_build()
SOURCES = build.source_paths()
NAMES = list(SOURCES)

# Runs in a fresh interpreter: execute notebooks one after another in one kernel, and print
# a JSON object of each notebook's failure (the failing cell and its traceback) or None.
# Before each notebook a cell clears the namespace, closes the figures and returns to the
# notebooks' folder, so that a notebook runs as in a fresh kernel but for the modules
# already imported and the programs already compiled: a name it uses but never defines, an
# import it leaves out, still fails it. A kernel that dies is replaced for the next one.
# The kernel talks over IPC sockets in a folder of its own, not TCP: two kernels that
# start at once cannot pick the same port (a TCP kernel can lose that race and never
# answer, "Address already in use").
RUNNER = """
import json
import os
import sys
import tempfile
import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

timeout, cwd, paths = int(sys.argv[1]), sys.argv[2], sys.argv[3:]
RESET = (
    "%reset -f\\nimport os as _os, matplotlib.pyplot as _plt\\n"
    f"_os.chdir({cwd!r})\\n_plt.close('all')\\n%reset -f"
)
client, failures = None, {}
for path in paths:
    notebook = nbformat.read(path, as_version=4)
    notebook.cells.insert(0, nbformat.v4.new_code_cell(RESET))
    if client is None:
        client = NotebookClient(
            notebook, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": cwd}}
        )
        client.km = client.create_kernel_manager()
        client.km.transport = "ipc"
        client.km.ip = os.path.join(tempfile.mkdtemp(prefix="nb-kernel-"), "kernel")
    else:
        client.nb = notebook
    try:
        client.execute(cleanup_kc=False)  # the kernel stays up for the next notebook
        failures[path] = None
    except CellExecutionError as error:
        failures[path] = str(error)
    except Exception as error:  # the kernel died or stopped answering: a fresh one
        failures[path] = f"{type(error).__name__}: {error}"
        client._cleanup_kernel()
        client = None
if client is not None:
    client._cleanup_kernel()
print(json.dumps(failures))
"""


def _execute(paths: list[pathlib.Path]) -> dict[str, str | None]:
    """Each notebook's failure (None if it ran), the notebooks run in one kernel."""
    env = dict(os.environ, **{build.QUICK_VARIABLE: "1"})
    command = [sys.executable, "-c", RUNNER, str(CELL_TIMEOUT), str(NOTEBOOK_DIR)]
    run = subprocess.run(
        command + [str(p) for p in paths],
        env=env,
        capture_output=True,
        text=True,
        timeout=CELL_TIMEOUT * 4 * len(paths),
    )
    try:
        return json.loads(run.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        reason = f"the runner exited with {run.returncode}:\n{run.stderr[-6000:]}"
        return {str(p): reason for p in paths}


@pytest.fixture(scope="module")
def quick_runs(tmp_path_factory) -> dict[str, str | None]:
    folder = tmp_path_factory.mktemp("notebooks")
    paths = {}
    for name, source in SOURCES.items():
        paths[name] = folder / f"{name}.ipynb"
        nbformat.write(build.notebook_from_source(source), paths[name])
    # One kernel for all: a second one beside it would import JAX again and compile again
    # the programs the notebooks share, while the other pytest worker keeps the second
    # core busy anyway.
    failures = _execute(list(paths.values()))
    return {name: failures[str(paths[name])] for name in paths}


def test_the_seven_notebooks_have_sources_and_saved_notebooks():
    assert NAMES == [
        "01_model_tour",
        "02_gait_maps",
        "03_gait_optimisation",
        "04_friction_identification",
        "05_stick_slip",
        "06_obstacle_aided_locomotion",
        "07_gait_stability",
    ]
    saved = sorted(path.stem for path in NOTEBOOK_DIR.glob("[0-9][0-9]_*.ipynb"))
    assert saved == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_saved_notebook_matches_its_source(name):
    saved = nbformat.read(NOTEBOOK_DIR / f"{name}.ipynb", as_version=4)
    built = build.notebook_from_source(SOURCES[name])
    assert build.cell_sources(saved) == build.cell_sources(built), (
        f"{name}.ipynb differs from {name}.py: run `python notebooks/build.py {name}`"
    )


@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs_in_quick_mode(quick_runs, name):
    failure = quick_runs[name]
    assert failure is None, f"{name} failed in quick mode:\n{failure[-6000:]}"


def _code_cells(notebook):
    return [c for c in notebook.cells if c.cell_type == "code"]


@pytest.mark.parametrize("name", NAMES)
def test_notebook_switches_on_float64_first_and_reads_quick_mode_once(name):
    cells = _code_cells(build.notebook_from_source(SOURCES[name]))
    assert 'jax.config.update("jax_enable_x64", True)' in cells[0].source
    readers = [c for c in cells if build.QUICK_VARIABLE in c.source]
    assert len(readers) == 1, f"{len(readers)} cells read {build.QUICK_VARIABLE}"
    assert cells.index(readers[0]) <= 2, "the quick-mode switch should be near the top"


@pytest.mark.parametrize("name", NAMES)
def test_saved_notebook_carries_full_outputs_without_errors_or_local_paths(name):
    path = NOTEBOOK_DIR / f"{name}.ipynb"
    assert path.stat().st_size < MAX_SIZE, f"{name} is {path.stat().st_size / 1e6:.2f} MB"
    cells = _code_cells(nbformat.read(path, as_version=4))
    assert all(c.execution_count is not None for c in cells), f"{name} has unexecuted cells"
    outputs = [o for c in cells for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"], f"{name} saved an error"
    assert any("image/png" in o.get("data", {}) for o in outputs), f"{name} has no figure"
    text = "\n".join(build.output_text(o) for o in outputs)
    for place in {str(ROOT), os.path.expanduser("~"), tempfile.gettempdir()}:
        if len(place) > 1:
            assert place not in text, f"{name}'s outputs mention a local path"
