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


def test_result_files_the_readmes_cite_are_in_the_repository():
    """Every benchmarks/results/ file (or glob) README.md and benchmarks/README.md point
    to exists, and is tracked by git (an ignore rule once hid them from commits)."""
    root = README.parent
    git = subprocess.run(["git", "ls-files", "benchmarks/results"], cwd=root, capture_output=True, text=True)
    in_git = git.returncode == 0  # not in a source copy without .git
    tracked = set(git.stdout.split())
    cited = set()
    for doc in (README, root / "benchmarks" / "README.md"):
        cited |= set(re.findall(r"benchmarks/results/([\w.?*\[\]-]+)", doc.read_text()))
    assert cited, "no result files cited"
    for pattern in sorted(cited):
        found = sorted(root.glob(f"benchmarks/results/{pattern}"))
        assert found, f"benchmarks/results/{pattern}: no such file"
        if in_git:  # a git checkout (CI clones): the files must be committed
            missing = [p.name for p in found if f"benchmarks/results/{p.name}" not in tracked]
            assert not missing, f"not committed: {missing}"
