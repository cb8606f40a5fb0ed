"""The README's Python examples run as written (in one namespace, in order)."""

import os
import re

import pytest

README = os.path.join(os.environ.get("TETRACAST_SOURCE_DIR", ""), "README.md")


def python_blocks():
    with open(README) as f:
        text = f.read()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    # ParaView's block runs in pvbatch (Testing/ParaView), not in /usr/bin/python3.
    return [b for b in blocks if "paraview.simple" not in b]


def test_readme_has_python_examples():
    assert len(python_blocks()) >= 2


def test_readme_python_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("TETRACAST_TEST_OUTPUT", str(tmp_path))
    namespace = {}
    # First pass writes the regression baseline of the example, the second compares with it.
    monkeypatch.setenv("TETRACAST_UPDATE_BASELINES", "1")
    for block in python_blocks():
        exec(compile(block, README, "exec"), namespace)
    assert os.path.exists(tmp_path / "Baseline" / "my_scene.png")
    assert os.path.getsize(tmp_path / "head.png") > 1000
    monkeypatch.setenv("TETRACAST_UPDATE_BASELINES", "0")
    for block in python_blocks()[1:]:
        exec(compile(block, README, "exec"), namespace)
    assert namespace["mapper"].GetNumberOfLostRays() == 0


def test_readme_cpp_example_is_the_tested_one():
    """The README's C++ block is, line for line (comments aside), the example that
    Testing/Cxx/TestTetraCastPipeline.cxx builds and runs as cxx.TestTetraCastPipeline."""
    with open(README) as f:
        block = re.findall(r"```cpp\n(.*?)```", f.read(), re.S)[0]
    test = os.path.join(os.environ.get("TETRACAST_SOURCE_DIR", ""), "Testing", "Cxx",
                        "TestTetraCastPipeline.cxx")
    with open(test) as f:
        tested = {line.split("//")[0].strip() for line in f}
    lines = [line.split("//")[0].strip() for line in block.splitlines()]
    lines = [line for line in lines if line]
    assert len(lines) >= 6
    missing = [line for line in lines if line not in tested]
    assert not missing, missing
