"""The README stays true: its Python examples run and print what they say, its commands
exist, and its tables are what tools/readme_tables.py makes from the committed files."""

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))


def load_tables():
    spec = importlib.util.spec_from_file_location("readme_tables", ROOT / "tools" / "readme_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tables = load_tables()


def python_blocks(text):
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def expected_prints(code):
    """What each ``print(...)  # OUTPUT: note`` line of ``code`` says it prints (before any ': ')."""
    return [m.split(": ")[0].strip() for m in re.findall(r"^\s*print\(.*\)\s*#\s*(.*)$", code, flags=re.M)]


@pytest.mark.parametrize("index", range(len(python_blocks(README.read_text()))))
def test_readme_python_example_runs_and_prints_what_it_says(index, tmp_path):
    code = python_blocks(README.read_text())[index]
    expected = expected_prints(code)
    assert expected, f"example {index} prints nothing it documents"
    # In a fresh interpreter in an empty folder, with numpy alone: the runtime must not need the training side.
    check = code + "\nimport sys\nassert not {'torch', 'onnx', 'onnxruntime', 'qtg_export'} & set(sys.modules)\n"
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines() == expected


def test_readme_has_python_examples():
    assert len(python_blocks(README.read_text())) >= 2


def test_readme_quick_start_commands_are_the_makefile_targets():
    text = README.read_text()
    quick = text.split("## Quick start", 1)[1].split("##", 1)[0]
    commands = re.findall(r"^(make \w+)", quick, flags=re.M)
    assert commands == ["make demo", "make test"]
    makefile = (ROOT / "Makefile").read_text()
    for c in commands:
        assert re.search(rf"^{c.split()[1]}:", makefile, flags=re.M), c
    assert "make test" in (ROOT / ".ci" / "run").read_text()


def test_readme_cli_table_has_every_subcommand():
    from qtg_export import cli

    text = README.read_text().split("## CLI", 1)[1].split("\n## ", 1)[0]
    listed = re.findall(r"^\| `(\w+)` \|", text, flags=re.M)
    expected = ["prepare", "train"] + [name for name, _, _ in cli.COMMANDS]
    assert sorted(listed) == sorted(expected)


def test_readme_is_a_page_a_newcomer_reads():
    assert len(README.read_text().splitlines()) <= 310


def test_readme_tables_are_what_the_script_makes_from_the_committed_files():
    text = README.read_text()
    assert tables.build(text) == text, "README tables are stale: run python tools/readme_tables.py"


def test_readme_tables_name_committed_files():
    named = tables.blocks(README.read_text())
    assert set(named) == set(tables.BLOCKS)
    tracked = git_tracked()
    for paths in named.values():
        for p in paths:
            assert (ROOT / p).is_file(), p
            if tracked is not None:
                assert p in tracked, f"{p}: not committed"


def test_results_table_figures_come_from_the_file():
    """Spot check: the 30-frame QTG cell of the first kind is the file's figure."""
    text = README.read_text()
    path = tables.blocks(text)["results"][0]
    results = json.loads((ROOT / path).read_text())
    n = str(tables.main_length(results))
    r = results["by_length"][n]
    kind = next(iter(r["by_kind"]))
    v = r["vs_interpolation"]["qtg"]["per_kind"][kind]
    line = next(x for x in text.splitlines() if x.startswith(f"| {n} | {kind} |"))
    assert f"| {v['mpjpe_cm']:.2f} | {v['ratio']:.2f} | {100 * v['windows_worse']:.0f}% |" in line


def test_results_table_is_the_shipped_models():
    """The README's results were made by the weight file it ships (results.json records
    the sha256 of the weights its qtg rows ran), not by an earlier or another model."""
    import qtg_runtime

    path = tables.blocks(README.read_text())["results"][0]
    model = json.loads((ROOT / path).read_text()).get("model")
    assert model is not None, f"{path}: records no model (rerun qtg evaluate)"
    assert model["sha256"] == qtg_runtime.load_model().sha256, f"{path}: made by another model than the shipped one"
    assert model["gate"], f"{path}: evaluated with the gate off, which is not how the model ships"


def stale_copy(tmp_path):
    """A copy of the repository's README and files whose results table has one figure changed."""
    readme = tmp_path / "README.md"
    text = README.read_text()
    body = text.split("<!-- results:begin", 1)[1]
    changed = re.sub(r"\| (\d+\.\d\d) \|", lambda m: f"| {float(m.group(1)) + 1:.2f} |", body, count=1)
    readme.write_text(text.split("<!-- results:begin", 1)[0] + "<!-- results:begin" + changed)
    return readme


def test_check_fails_on_a_stale_readme_and_the_script_repairs_it(tmp_path, capsys):
    readme = stale_copy(tmp_path)
    assert tables.main(["--check", "--readme", str(readme)]) == 1
    assert "tables differ" in capsys.readouterr().err
    assert tables.main(["--readme", str(readme)]) == 0
    assert readme.read_text() == README.read_text()
    assert tables.main(["--check", "--readme", str(readme)]) == 0


def test_the_script_reads_the_results_version_evaluate_writes():
    """tools/readme_tables.py keeps its own copy (it imports nothing of qtg_export)."""
    from qtg_export import evaluate

    assert tables.RESULTS_VERSION == evaluate.RESULTS_VERSION


def test_script_errors_name_the_file(tmp_path, capsys):
    readme = tmp_path / "README.md"
    shutil.copy(README, readme)
    assert tables.main(["--readme", str(readme), "--results", "results/none/results.json"]) == 2
    assert "results/none/results.json: no such file" in capsys.readouterr().err
    bad = tmp_path / "r.json"
    bad.write_text(json.dumps({"version": 1}))
    with pytest.raises(ValueError, match=f"r.json: not a qtg evaluate results.json of version {tables.RESULTS_VERSION}"):
        tables.build(README.read_text(), {"results": [bad.name]}, root=tmp_path)
    readme.write_text("no markers\n")
    assert tables.main(["--readme", str(readme)]) == 2
    assert "no '<!-- model:begin FILE -->'" in capsys.readouterr().err


def git_tracked():
    git = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    return set(git.stdout.split()) if git.returncode == 0 else None  # None: a source copy without .git


def test_result_files_the_docs_cite_are_in_the_repository():
    """Every result file (or glob) the READMEs and docs/ point to exists and is tracked by git
    (an ignore rule once hid them from commits)."""
    tracked = git_tracked()
    cited = set()
    for doc in [README, ROOT / "benchmarks" / "README.md"] + DOCS:
        text = doc.read_text()
        cited |= {f"benchmarks/results/{m}" for m in re.findall(r"benchmarks/results/([\w.?*\[\]-]+)", text)}
        cited |= set(re.findall(r"(?<![\w/])(results/[\w-]+/[\w.-]+\.(?:json|md|csv|png))", text))
    assert cited, "no result files cited"
    for pattern in sorted(cited):
        found = sorted(ROOT.glob(pattern))
        assert found, f"{pattern}: no such file"
        if tracked is not None:  # a git checkout (CI clones): the files must be committed
            missing = [p.name for p in found if p.relative_to(ROOT).as_posix() not in tracked]
            assert not missing, f"not committed: {missing}"


def heading_anchors(path):
    """The anchors GitHub gives a Markdown file's headings: lower case, punctuation but
    hyphens dropped, spaces to hyphens (outside fenced code blocks)."""
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-")
            for h in re.findall(r"^#+ (.+)$", text, flags=re.M)}


def test_docs_links_resolve():
    """Every relative link in the README and docs/ names a file that exists, and every
    #anchor into a Markdown file one of its headings."""
    for doc in [README] + DOCS:
        for target, anchor in re.findall(r"\]\(([^)#:]*)(?:#([^)]*))?\)", doc.read_text()):
            path = doc.parent / target if target else doc
            assert path.exists(), f"{doc.name}: link to {target}"
            if anchor and path.suffix == ".md":
                assert anchor in heading_anchors(path), f"{doc.name}: link to {target}#{anchor}: no such heading"


def test_model_card_says_where_a_fine_tuned_model_started():
    init = {"checkpoint": "runs/a/best.pt", "epoch": 620, "global_step": 51460}
    assert tables._started({"init": init}) == "fine-tuned from `runs/a/best.pt` (epoch 620, step 51460), then its own "
    assert tables._started({}) == ""
    init = dict(init, checkpoint="qtg.npz", weights_sha256="8deec697050c29f9" + "0" * 48)
    assert tables._started({"init": init}).startswith("fine-tuned from `qtg.npz` (sha256 `8deec697050c29f9...`, epoch 620")
    assert "--w-safe 0.05 --init runs/a/best.pt" in tables.train_command({"args": {"w_safe": 0.05, "init": "runs/a/best.pt"}})


def test_recipe_shows_an_augmentations_options_only_when_it_is_on():
    args = {"augment": "mirror,posture", "p_mirror": 0.5, "p_reverse": 0.1, "p_posture": 0.3, "posture_deg": 40.0}
    line = tables.train_command({"args": args})
    assert "--augment mirror,posture --p-mirror 0.5 --p-posture 0.3 --posture-deg 40" in line
    assert "--p-reverse" not in line
