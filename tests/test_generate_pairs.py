"""``qtg generate --pairs LIST``: many transitions batched through the runtime, each the
file ``qtg generate --from A:F --to B:F`` writes (to float32 rounding), in 1 or N processes."""

import numpy as np
import pytest

from qtg_export import cli
from qtg_runtime import bvh


def qtg(capsys, *argv):
    try:
        code = cli.main(["generate", *map(str, argv)])
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture
def pair_list(sample_clips, tmp_path):
    a, b, c = sample_clips[:3]
    lst = tmp_path / "pairs.txt"
    lst.write_text(f"# A:FRAME B:FRAME [OUT]\n{a}:40 {b}:10\n\n{b} {c}:5  named.bvh.gz\n{c}:-10,{a}:0\n")
    return lst, [(a, 40, b, 10, f"{a.name[:-7]}-40_to_{b.name[:-7]}-10.bvh"), (b, -1, c, 5, "named.bvh.gz"),
                 (c, -10, a, 0, f"{c.name[:-7]}--10_to_{a.name[:-7]}-0.bvh")]


def same_motion(x, y):
    assert x.names == y.names and x.rotations.shape == y.rotations.shape
    assert np.abs(x.rotations - y.rotations).max() < 1e-3  # degrees, printed with 6 decimals
    assert np.abs(x.positions - y.positions).max() < 1e-3  # cm


@pytest.mark.parametrize("jobs", [1, 2])
def test_pairs_make_the_files_single_generate_makes(pair_list, tmp_path, capsys, jobs):
    lst, expected = pair_list
    out = tmp_path / f"out{jobs}"
    code, stdout, err = qtg(capsys, "--pairs", lst, "--out", out, "--jobs", jobs)
    assert code == 0, err
    assert "wrote 3 transitions" in stdout
    assert sorted(p.name for p in out.iterdir()) == sorted(e[4] for e in expected)
    for a, fa, b, fb, name in expected:
        single = tmp_path / f"single-{name}"
        assert qtg(capsys, "--from", f"{a}:{fa}", "--to", f"{b}:{fb}", "--out", single)[0] == 0
        same_motion(bvh.load(out / name), bvh.load(single))


def test_pairs_refuse_existing_outputs_and_bad_lines(pair_list, sample_clips, tmp_path, capsys):
    lst, expected = pair_list
    out = tmp_path / "out"
    assert qtg(capsys, "--pairs", lst, "--out", out)[0] == 0
    code, _, err = qtg(capsys, "--pairs", lst, "--out", out)
    assert code == 2 and "exists; pass --force" in err and len(err.strip().splitlines()) == 1
    assert qtg(capsys, "--pairs", lst, "--out", out, "--force")[0] == 0
    bad = tmp_path / "bad.txt"
    bad.write_text(f"{sample_clips[0]}:40 {sample_clips[1]}:10\n{sample_clips[0]}:40\n")
    code, _, err = qtg(capsys, "--pairs", bad, "--out", tmp_path / "x")
    assert code == 2 and f"{bad}:2: expected 'A.bvh:FRAME B.bvh:FRAME [OUT.bvh]'" in err
    bad.write_text(f"{sample_clips[0]}:99999 {sample_clips[1]}:10\n")
    code, _, err = qtg(capsys, "--pairs", bad, "--out", tmp_path / "y")
    assert code == 2 and str(sample_clips[0]) in err and "Traceback" not in err
    code, _, err = qtg(capsys, "--pairs", lst, "--out", tmp_path / "z", "--from", f"{sample_clips[0]}:40")
    assert code == 2 and "leave out --from" in err
    code, _, err = qtg(capsys, "--pairs", tmp_path / "none.txt", "--out", tmp_path / "z")
    assert code == 2 and "none.txt" in err


def test_a_bad_frame_anywhere_writes_nothing(sample_clips, tmp_path, capsys):
    lst = tmp_path / "pairs.txt"
    lines = [f"{sample_clips[0]}:{40 + i % 20} {sample_clips[1]}:10 out{i}.bvh" for i in range(300)]
    lines.append(f"{sample_clips[0]}:99999 {sample_clips[1]}:0")  # after more than one batch of good pairs
    lst.write_text("\n".join(lines) + "\n")
    code, _, err = qtg(capsys, "--pairs", lst, "--out", tmp_path / "out")
    assert code == 2 and str(sample_clips[0]) in err and "99999" in err, err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def far_clip(clip, path, cm=3e6):
    """``clip`` saved to ``path`` with its root moved ``cm`` along x."""
    motion = bvh.load(clip)
    motion.positions[:, 0, 0] += cm
    bvh.save(path, motion)
    return path


def test_every_pair_is_checked_as_the_model_checks_it_before_any_is_written(sample_clips, tmp_path, capsys):
    """Audit finding 17: 256 good pairs and a 257th whose B clip is 3e6 cm away (--place keep)
    failed in the second batch, after writing 256 files. The error names the list and line."""
    far = far_clip(sample_clips[1], tmp_path / "far.bvh")
    lst = tmp_path / "pairs.txt"
    lines = [f"{sample_clips[0]}:{40 + i % 20} {sample_clips[1]}:10 out{i}.bvh" for i in range(256)]
    lst.write_text("\n".join(lines + [f"{sample_clips[0]}:50 {far}:10 far.bvh"]) + "\n")
    code, _, err = qtg(capsys, "--pairs", lst, "--out", tmp_path / "out", "--place", "keep")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"qtg generate: error: {lst}:257: ") and "3e+06 cm" in err, err
    assert not (tmp_path / "out").exists()


def test_pair_errors_name_the_list_and_line(sample_clips, tmp_path, capsys):
    """Audit finding 18: a clip's error named no line of the list; a list that is not UTF-8
    gave Python's codec message without its file."""
    lst = tmp_path / "pairs.txt"
    lst.write_text(f"# header\n{sample_clips[0]}:40 {sample_clips[1]}:10\n{sample_clips[0]}:40 {tmp_path}/none.bvh\n")
    code, _, err = qtg(capsys, "--pairs", lst, "--out", tmp_path / "out")
    assert code == 2 and f"{lst}:3: clip B {tmp_path}/none.bvh: no such file" in err, err
    lst.write_text(f"{sample_clips[0]}:40 {sample_clips[1]}:99999\n")
    code, _, err = qtg(capsys, "--pairs", lst, "--out", tmp_path / "out")
    assert code == 2 and err.startswith(f"qtg generate: error: {lst}:1: ") and "99999" in err, err
    lst.write_bytes(f"{sample_clips[0]}:40 {sample_clips[1]}:10\n".encode() + b"\xff\xfe caf\xe9\n")
    code, _, err = qtg(capsys, "--pairs", lst, "--out", tmp_path / "out")
    assert code == 2 and f"--pairs {lst}:2: not UTF-8 text" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_an_error_while_writing_is_printed_after_the_progress_bar(pair_list, tmp_path, capsys, monkeypatch):
    """Audit finding 18: the error was printed on the progress bar's line."""
    from qtg_export import generate

    def full(path, motion, what="--out"):
        raise ValueError(f"{what} {path}: cannot write it (No space left on device)")

    monkeypatch.setattr(generate, "save_bvh", full)
    code, _, err = qtg(capsys, "--pairs", pair_list[0], "--out", tmp_path / "out")
    assert code == 2 and "transitions:" in err
    assert err.splitlines()[-1].startswith("qtg generate: error: ") and "No space left on device" in err, err
