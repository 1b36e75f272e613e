"""Atomic writes: a file appears complete under its name or not at all, and a write that
was killed part way leaves a temporary file that a later process can tell is stale."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from jaxsnake import _files


def test_an_atomic_write_appears_whole_and_leaves_nothing_behind(tmp_path):
    target = tmp_path / "out.txt"
    _files.write_text_atomic(target, "whole")
    assert target.read_text() == "whole"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_a_failed_write_removes_its_temporary_file_and_keeps_the_old_one(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), _files.atomic_path(target) as tmp:
        open(tmp, "w").write("half")
        raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_a_temporary_file_is_named_by_its_host_and_process(tmp_path):
    with _files.atomic_path(tmp_path / "chunk.npz") as tmp:
        name = os.path.basename(tmp)
        match = _files._OWNER.match(name)
        assert match is not None, name
        assert (match["host"], int(match["pid"])) == (_files._host(), os.getpid())
        assert name.endswith(".tmp.npz")


def test_only_the_temporaries_of_dead_processes_of_this_host_are_removed(tmp_path):
    finished = subprocess.Popen([sys.executable, "-c", "pass"])
    finished.wait()  # its pid no longer runs
    host = _files._host()
    names = {
        "dead": f".chunk-000001.{host}-{finished.pid}.x1.tmp.npz",
        "self": f".chunk-000002.{host}-{os.getpid()}.x2.tmp.npz",
        "alive": f".chunk-000003.{host}-{os.getppid()}.x3.tmp.npz",
        "other host": f".chunk-000004.elsewhere-{finished.pid}.x4.tmp.npz",
        "no owner": ".chunk-000005.x5.tmp.npz",  # an older name: its owner is unknown
        "a chunk": "chunk-000006.npz",
    }
    for name in names.values():
        (tmp_path / name).write_bytes(b"data")
    removed = _files.remove_stale_temporaries(tmp_path)
    assert [os.path.basename(p) for p in removed] == [names["dead"]]
    left = {p.name for p in tmp_path.iterdir()}
    assert left == set(names.values()) - {names["dead"]}
