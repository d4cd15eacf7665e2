"""The README's Python snippet runs verbatim after the README's first command.

Both are taken from README.md's text. They run in a scratch folder holding a copy of
``scenes/`` in which ``cantilever.json`` takes 8 steps instead of 120 (the only change,
for speed; the model, kinematics and quadrature are the README's).
"""
import json
import re
import shlex
import shutil
from pathlib import Path

import pytest

from smem_core.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _readme() -> str:
    return (ROOT / "README.md").read_text(encoding="utf-8")


def first_command() -> list[str]:
    """The smem part of the README's first command (after ``pip install . &&``)."""
    block = re.search(r"```\n(python3 -m pip install \. && (smem run [^\n]+))\n```", _readme())
    assert block, "README.md: the first command (pip install . && smem run ...) is not found"
    return shlex.split(block.group(2))[1:]


def python_snippet() -> str:
    section = _readme().split("## Python API", 1)[1]
    block = re.search(r"```python\n(.*?)```", section, re.S)
    assert block, "README.md: no ```python block in the section Python API"
    return block.group(1)


@pytest.fixture
def scratch(tmp_path, monkeypatch):
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path / "cache"))
    shutil.copytree(ROOT / "scenes", tmp_path / "scenes")
    path = tmp_path / "scenes" / "cantilever.json"
    data = json.loads(path.read_text())
    data["steps"] = 8
    path.write_text(json.dumps(data))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_the_python_snippet_runs_after_the_first_command(scratch):
    argv = first_command()
    assert argv[:2] == ["run", "scenes/cantilever.json"]
    assert main(argv + ["--no-progress"]) == 0
    assert json.loads((scratch / "out" / "cantilever" / "run.json").read_text())["status"] == "finished"
    namespace: dict = {}
    exec(compile(python_snippet(), "README.md (Python API)", "exec"), namespace)
    assert namespace["result"].status == "finished"
    assert namespace["x"].shape == (namespace["km"].quadrature_points.shape[0], 3)
    # the first command's run is still there, and the snippet runs again (as a reader may do)
    assert json.loads((scratch / "out" / "cantilever" / "run.json").read_text())["status"] == "finished"
    exec(compile(python_snippet(), "README.md (Python API)", "exec"), {})
