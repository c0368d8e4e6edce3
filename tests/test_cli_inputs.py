"""What commands read is never written over, and bad options are one line (exit code 2)
before any work: ``qtg bench``'s --json and limits, and the shared guards of
:mod:`qtg_export.paths` (audit findings 4, 16, 23)."""

import subprocess
import sys

import pytest

from qtg_export import cli, paths
from qtg_runtime import model as rm


def one_line_error(capsys, argv):
    """The one line ``qtg ARGV`` prints on stderr, asserting exit code 2."""
    assert cli.main([str(a) for a in argv]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"qtg {argv[0]}: error: "), lines
    return lines[0]


def test_bench_json_is_never_an_input(tmp_path, sample_cache, capsys):
    """Audit finding 4: ``--model victim.npz --json victim.npz`` replaced the model by JSON."""
    victim = tmp_path / "victim.npz"
    victim.write_bytes(open(rm.default_path(), "rb").read())
    before = victim.read_bytes()
    line = one_line_error(capsys, ["bench", "--model", victim, "--json", victim, "--engines", "numpy"])
    assert f"--json {victim} is an input file (--model)" in line
    assert victim.read_bytes() == before
    data = tmp_path / "data.npz"
    data.write_bytes(sample_cache.read_bytes())
    line = one_line_error(capsys, ["bench", "--data", data, "--json", data, "--engines", "numpy"])
    assert f"--json {data} is an input file (--data)" in line
    assert data.read_bytes() == sample_cache.read_bytes()


@pytest.mark.parametrize("argv,words", [
    (["--batch", "99999999999999999999"], "--batch: 99999999999999999999 is more than 65536"),
    (["--batch", "1,65537"], "--batch: 65537 is more than 65536"),
    (["--max-time", "-1"], "--max-time must be a number of seconds >= 0, got -1"),
    (["--max-time", "nan"], "--max-time must be a number of seconds >= 0, got nan"),
    (["--max-time", "inf"], "--max-time must be a number of seconds >= 0, got inf"),
])
def test_bench_limits_are_checked_before_any_work(capsys, monkeypatch, argv, words):
    """Audit finding 23: a huge --batch ran the whole set-up, then 'Maximum allowed size
    exceeded'; --max-time -1 and nan were taken."""
    from qtg_export import bench

    monkeypatch.setattr(bench, "_bench", lambda *a: pytest.fail("the bench started"))
    assert words in one_line_error(capsys, ["bench", *argv, "--engines", "numpy"])


def test_outputs_are_never_inputs_nor_in_an_input_folder(tmp_path):
    folder = tmp_path / "clips"
    folder.mkdir()
    (folder / "a.bvh").write_text("clip")
    inputs = [("--data", str(folder)), ("--model", None)]
    for out in (folder, folder / "a.bvh", folder / "new.npz", folder / "sub" / "new.npz"):
        with pytest.raises(ValueError, match=f"the input folder {folder} |is an input file"):
            paths.check_outputs([("--out", str(out))], inputs, force=True)
    paths.check_outputs([("--out", str(tmp_path / "clips.npz"))], inputs, force=False)  # beside it: fine
    with pytest.raises(ValueError, match="holds --data"):
        paths.check_not_inside(str(tmp_path), [("--data", str(folder / "a.bvh"))])
    paths.check_not_inside(str(tmp_path / "run"), [("--data", str(folder / "a.bvh"))])


def test_a_new_folder_goes_again_when_nothing_was_written_in_it(tmp_path):
    """:func:`qtg_export.paths.new_folder` (``qtg demo``, audit finding 16): the folders it
    made go on a failure while they are empty; a folder that was there, or one holding a
    file, stays."""
    there = tmp_path / "there"
    there.mkdir()
    with pytest.raises(ValueError), paths.new_folder(there / "a" / "b"):
        raise ValueError("failed")
    assert there.is_dir() and not (there / "a").exists()
    with pytest.raises(ValueError), paths.new_folder(there / "a" / "b"):
        (there / "a" / "b" / "written").write_text("x")
        raise ValueError("failed")
    assert (there / "a" / "b" / "written").is_file()


CLOSED_STDOUT = """
import os, sys
if sys.argv[1] == "stdout":
    read, write = os.pipe()
    os.close(read)  # the reader has gone, as `qtg ops | head -1` after its line
    os.dup2(write, 1)
from qtg_export import cli, ops
def chatty(a):
    print("a line\\n" * 10)
    if sys.argv[1] == "other-pipe":  # another pipe breaking, stdout open: not hidden
        raise BrokenPipeError(32, "Broken pipe")
ops.run_ops = chatty
sys.exit(cli.main(["ops"]))
"""


@pytest.mark.parametrize("case", ["stdout", "other-pipe"])
def test_a_closed_stdout_is_a_quiet_stop(case):
    """``qtg ... | head``: no traceback, exit code 141 (a shell's for SIGPIPE); a broken pipe
    elsewhere still raises."""
    done = subprocess.run([sys.executable, "-c", CLOSED_STDOUT, case], capture_output=True, text=True, timeout=300)
    if case == "stdout":
        assert done.returncode == 141 and done.stderr == "", done.stderr
    else:
        assert done.returncode == 1 and "BrokenPipeError" in done.stderr and "Traceback" in done.stderr
