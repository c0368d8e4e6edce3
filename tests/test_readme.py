"""The README stays true: its Python example runs and prints what it says."""

import re
import subprocess
import sys
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def python_blocks(text):
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_python_example_runs_and_prints_the_documented_shapes():
    blocks = python_blocks(README.read_text())
    assert blocks, "README has no ```python example"
    code = blocks[0]
    expected = re.search(r"print\(new_root.shape, new_rot.shape\)\s*#\s*(.*)", code).group(1).strip()
    # In a fresh interpreter, and with numpy alone: the runtime must not need the training side.
    check = code + "\nimport sys\nassert not {'torch', 'onnx', 'onnxruntime', 'qtg_export'} & set(sys.modules)\n"
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == expected


def test_readme_quick_start_commands_are_the_makefile_targets():
    text = README.read_text()
    quick = text.split("## Quick start", 1)[1].split("##", 1)[0]
    commands = re.findall(r"^(make \w+)", quick, flags=re.M)
    assert commands == ["make demo", "make test"]
    makefile = (README.parent / "Makefile").read_text()
    for c in commands:
        assert re.search(rf"^{c.split()[1]}:", makefile, flags=re.M), c
    assert "make test" in (README.parent / ".ci" / "run").read_text()
