"""tools/release_figures.py: the figures a release's notes quote, read from qtg evaluate files."""

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def figures():
    spec = importlib.util.spec_from_file_location("release_figures", ROOT / "tools" / "release_figures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def kind(windows, ratio, worse, first3=0.5):
    return {"windows": windows, "ratio": ratio, "windows_worse": worse, "first3_ratio": first3}


def write_results(folder, per_kind, version=3, methods=None, holdout_kinds=None):
    """A results.json of one length (30 frames) with the per-kind figures given (and their
    mean, as qtg evaluate writes it beside them); ``holdout_kinds`` None: not recorded."""
    folder.mkdir(parents=True, exist_ok=True)
    mean_kind = sum(k["ratio"] for k in per_kind.values()) / len(per_kind)
    doc = {"version": version, "split": "test", "model": {"sha256": "ab" * 32},
           **({} if holdout_kinds is None else {"holdout_kinds": holdout_kinds}),
           "by_length": {"30": {"methods": methods or {},
                                "vs_interpolation": {"qtg": {"windows_worse": 0.25, "windows_worse_10pct": 0.125,
                                                             "mean_kind_ratio": mean_kind, "per_kind": per_kind}}}}}
    (folder / "results.json").write_text(json.dumps(doc))
    return folder


def test_mean_of_kinds_and_the_other_kinds_share(figures, tmp_path):
    # walk: 100 windows, none worse; wave: 300 windows, 30 worse; held: 100 windows, 50 worse
    folder = write_results(tmp_path / "r", {"walk": kind(100, 0.2, 0.0), "wave": kind(300, 0.5, 0.1, 0.7),
                                            "held": kind(100, 0.9, 0.5)})
    lines = figures.report(folder, ["held", "not-there"])
    assert lines[0].startswith(f"{folder / 'results.json'} (model sha256 abababab, split test)")
    assert "mean of per-kind ratios 0.533" in lines[1]  # (0.2 + 0.5 + 0.9) / 3
    assert "windows worse 25.0% (12.5% by over 10%)" in lines[1]
    assert "worst first-3 ratio 0.70" in lines[1]
    assert lines[2] == "  held 0.90x, 50% worse; the other kinds 7.5% worse"  # 30 of 400
    assert not any("not-there" in line for line in lines)


def test_the_held_out_kinds_default_to_those_the_file_records(figures, tmp_path, capsys):
    per_kind = {"walk": kind(100, 0.2, 0.0), "held": kind(100, 0.9, 0.5)}
    recorded = write_results(tmp_path / "new", per_kind, holdout_kinds=["held"])
    assert figures.main([str(recorded)]) == 0
    out = capsys.readouterr().out
    assert "  held 0.90x, 50% worse; the other kinds 0.0% worse" in out
    assert figures.main([str(recorded), "--holdout", "walk"]) == 0  # --holdout replaces the recorded list
    out = capsys.readouterr().out
    assert "  walk 0.20x, 0% worse; the other kinds 50.0% worse" in out and "  held " not in out
    older = write_results(tmp_path / "old", per_kind)  # written before results.json recorded them
    assert figures.main([str(older)]) == 0
    out = capsys.readouterr().out
    assert "does not record its held-out kinds: name them with --holdout" in out and "  held " not in out


def test_foot_skate_against_the_truth_and_the_clean_ups_cost(figures, tmp_path):
    methods = {"qtg": {"foot_skate_cm": 0.2, "mpjpe_cm": 1.01}, "qtg_no_feet": {"foot_skate_cm": 0.3, "mpjpe_cm": 1.0},
               "ground_truth": {"foot_skate_cm": 0.25}}
    folder = write_results(tmp_path / "r", {"walk": kind(10, 0.2, 0.0)}, methods=methods)
    skate = [line for line in figures.report(folder, []) if "foot skate" in line]
    assert skate == ["  foot skate 0.200 cm/frame, 0.80x the truth's 0.250 (without the clean-up 0.300, 1.20x); "
                     "MPJPE +1.0% by the clean-up"]


def test_the_shipped_results_agree_with_the_readme_table(figures):
    """Over the committed file: this tool's mean of per-kind ratios (three decimals) is the
    README's 'mean of per-kind ratios' row (two, from tools/readme_tables.py) at every length,
    to rounding."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    table = dict(re.findall(r"^\| (\d+) \| mean of per-kind ratios \|  \|  \|  \| ([0-9.]+) \|", readme, re.M))
    lines = figures.report(ROOT / "results" / "test", [])
    ours = dict(re.findall(r"^(\d+) frames: mean of per-kind ratios ([0-9.]+)", "\n".join(lines), re.M))
    assert set(ours) == set(table) and len(ours) >= 3
    for length, value in ours.items():
        assert abs(float(value) - float(table[length])) <= 0.0055, (length, value, table[length])


def test_bad_folders_are_named(figures, tmp_path, capsys):
    assert figures.main([str(tmp_path / "missing")]) == 2
    assert "missing/results.json: no such file" in capsys.readouterr().err
    write_results(tmp_path / "old", {"walk": kind(10, 0.2, 0.0)}, version=2)
    assert figures.main([str(tmp_path / "old")]) == 2
    assert "not a qtg evaluate results.json of version 3 (version 2)" in capsys.readouterr().err
    write_results(tmp_path / "r", {"walk": kind(10, 0.2, 0.0)})
    assert figures.main([str(tmp_path / "r"), "--method", "new"]) == 2
    assert "length 30 has no 'new' against interpolation (it has qtg; --method names another)" in capsys.readouterr().err
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "results.json").write_text("{not json")
    assert figures.main([str(tmp_path / "bad")]) == 2
    assert "bad/results.json: not a JSON file" in capsys.readouterr().err


def test_a_closed_stdout_is_a_quiet_stop(tmp_path):
    """``release_figures.py ... | head -1``: no traceback, exit code 141."""
    folder = write_results(tmp_path / "r", {"walk": kind(10, 0.2, 0.0)})
    script = ("import os, runpy, sys\n"
              "read, write = os.pipe(); os.close(read); os.dup2(write, 1)\n"
              f"sys.argv = ['release_figures.py', {str(folder)!r}]\n"
              f"runpy.run_path({str(ROOT / 'tools' / 'release_figures.py')!r}, run_name='__main__')\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 141 and done.stderr == "", done.stderr
