"""Shared fixtures: the project's C++ tools are the other side of every
round trip, so these tests need `make` to have built bin/ first."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "formats", "python"))
BIN = os.environ.get("SLF_BIN", os.path.join(ROOT, "bin"))


def tool(name):
    path = os.path.join(BIN, name)
    if not os.access(path, os.X_OK):
        pytest.fail(f"{path} is missing: run make first (or set SLF_BIN)")
    return path


def run_tool(name, *args, stdin=None):
    """(exit status, stderr) of a C++ tool."""
    p = subprocess.run([tool(name), *map(str, args)], input=stdin, capture_output=True)
    return p.returncode, p.stderr.decode()


def cpp_error(name, *args):
    """The C++ tool's one-line error with its 'tool: ' prefix removed;
    fails the test if the tool succeeded."""
    rc, err = run_tool(name, *args)
    assert rc != 0, f"{name} accepted what it should refuse"
    line = err.strip().splitlines()[-1]
    prefix = name + ": "
    return line[len(prefix):] if line.startswith(prefix) else line


@pytest.fixture
def data():
    return os.path.join(ROOT, "tests", "data")
