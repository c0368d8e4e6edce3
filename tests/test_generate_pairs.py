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
