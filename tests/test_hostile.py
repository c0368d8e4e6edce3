"""Every ``qtg`` subcommand on bad input (issue 14): a user error is one line on stderr
that names the file or option, and exit code 2; a Python traceback is a bug of ours.

Each case runs ``qtg_export.cli.main([...])`` in-process, as the ``qtg`` script does.
"""

import gzip
import io
import tarfile

import pytest

from qtg_export import cli
from qtg_runtime import model as rm

from test_bvh import SMALL, L_TIME, edit


@pytest.fixture(scope="module")
def bad(tmp_path_factory, sample_cache):
    """Paths of hostile inputs, by name."""
    root = tmp_path_factory.mktemp("hostile")
    model = open(rm.default_path(), "rb").read()
    (root / "cut-model.npz").write_bytes(model[: len(model) // 2])
    cache = sample_cache.read_bytes()
    (root / "cut-cache.npz").write_bytes(cache[: len(cache) // 2])
    (root / "bad.pt").write_bytes(b"\x80\x02 not a checkpoint" * 10)
    (root / "afile").write_text("a file where a folder should be")
    (root / "folder.bvh").mkdir()
    slow = root / "slow"
    slow.mkdir()
    (slow / "slow.bvh").write_text(edit(L_TIME, "Frame Time: 1000000"))
    (root / "slow.bvh").write_text(edit(L_TIME, "Frame Time: 1000000"))
    (root / "good.bvh").write_text(SMALL)
    (root / "model.onnx").write_bytes(open(rm.default_path()[:-4] + ".onnx", "rb").read())
    for name, member, data in (("badgzip.tar.xz", "clips/a.bvh.gz", b"\x1f\x8b\x08 this is no gzip stream"),
                               ("utf16.tar.xz", "clips/b.bvh", SMALL.encode("utf-16"))):
        with tarfile.open(root / name, "w:xz") as tar:
            info = tarfile.TarInfo(member)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    (root / "damaged.tar.xz").write_bytes(open(root / "utf16.tar.xz", "rb").read()[:60])
    (root / "gz.bvh.gz").write_bytes(gzip.compress(SMALL.encode())[:40])
    return root


# (id, argv with {name} for a path under the fixture's folder, text stderr must hold)
CASES = [
    ("prepare missing folder", ["prepare", "--data", "{missing}", "--out", "{out}/c.npz", "--quiet"], "{missing}"),
    ("prepare frame time", ["prepare", "--data", "{slow}", "--out", "{out}/c.npz", "--quiet"], "slow.bvh, line 18"),
    ("prepare bad gzip member", ["prepare", "--data", "{badgzip.tar.xz}", "--out", "{out}/c.npz", "--quiet"],
     "badgzip.tar.xz:clips/a.bvh.gz"),
    ("prepare utf-16 member", ["prepare", "--data", "{utf16.tar.xz}", "--out", "{out}/c.npz", "--quiet"],
     "utf16.tar.xz:clips/b.bvh"),
    ("prepare damaged archive", ["prepare", "--data", "{damaged.tar.xz}", "--out", "{out}/c.npz", "--quiet"],
     "damaged.tar.xz: damaged archive"),
    ("prepare --transition 0", ["prepare", "--data", "{slow}", "--out", "{out}/c.npz", "--transition", "0", "--quiet"],
     "--transition"),
    ("prepare --out in a file", ["prepare", "--data", "{good.bvh}", "--out", "{afile}/c.npz", "--quiet"], "{afile}/c.npz"),
    ("train --batch 0", ["train", "--data", "{cut-cache.npz}", "--out", "{out}/run", "--batch", "0"], "--batch"),
    ("train --batch -1", ["train", "--data", "{cut-cache.npz}", "--out", "{out}/run", "--batch", "-1"], "--batch"),
    ("train --threads 0", ["train", "--data", "{cut-cache.npz}", "--out", "{out}/run", "--threads", "0"], "--threads"),
    ("train --stride 0", ["train", "--data", "{cut-cache.npz}", "--out", "{out}/run", "--stride", "0"], "--stride"),
    ("train --epochs 0", ["train", "--data", "{cut-cache.npz}", "--out", "{out}/run", "--epochs", "0"], "--epochs"),
    ("train --lr nan", ["train", "--data", "{cut-cache.npz}", "--out", "{out}/run", "--lr", "nan"], "--lr"),
    ("train damaged cache", ["train", "--data", "{cut-cache.npz}", "--out", "{out}/run", "--quiet"], "cut-cache.npz"),
    ("export damaged checkpoint", ["export", "{bad.pt}", "--npz", "{out}/m.npz"], "bad.pt"),
    ("export onto its input", ["export", "{bad.pt}", "--npz", "{bad.pt}"], "bad.pt"),
    ("check damaged model", ["check", "{cut-model.npz}", "{model.onnx}"], "cut-model.npz"),
    ("evaluate damaged cache", ["evaluate", "--data", "{cut-cache.npz}", "--out", "{out}/ev", "--quiet"], "cut-cache.npz"),
    ("evaluate damaged model", ["evaluate", "--data", "{good.bvh}", "--model", "{cut-model.npz}", "--out", "{out}/ev",
                                "--quiet", "--no-plot"], "cut-model.npz"),
    ("bench damaged model", ["bench", "--model", "{cut-model.npz}", "--engines", "numpy"], "cut-model.npz"),
    ("bench --batch 0", ["bench", "--batch", "0", "--engines", "numpy"], "--batch"),
    ("generate damaged model", ["generate", "--from", "{good.bvh}", "--to", "{good.bvh}", "--model", "{cut-model.npz}", "--out", "{out}/g.bvh"],
     "cut-model.npz"),
    ("generate frame time", ["generate", "--from", "{slow.bvh}", "--to", "{good.bvh}", "--out", "{out}/g.bvh"], "slow.bvh, line 18"),
    ("generate folder as clip", ["generate", "--from", "{good.bvh}", "--to", "{folder.bvh}", "--out", "{out}/g.bvh"], "folder.bvh"),
    ("generate truncated gzip", ["generate", "--from", "{gz.bvh.gz}", "--to", "{good.bvh}", "--out", "{out}/g.bvh"], "gz.bvh.gz"),
    ("generate --png in a file", ["generate", "--from", "{good.bvh}", "--to", "{good.bvh}", "--method", "interpolation",
                                  "--out", "{out}/png.bvh", "--png", "{afile}/x.png"], "{afile}/x.png"),
    ("generate --length 0", ["generate", "--from", "{good.bvh}", "--to", "{good.bvh}", "--out", "{out}/g.bvh", "--length", "0"], "--length"),
    ("demo damaged model", ["demo", "--model", "{cut-model.npz}", "--out", "{out}/demo", "--no-gif"], "cut-model.npz"),
    ("ops damaged model", ["ops", "--model", "{cut-model.npz}"], "cut-model.npz"),
    ("ops --latent 0", ["ops", "--latent", "0"], "--latent"),
    ("calibrate damaged checkpoint", ["calibrate", "{bad.pt}", "--data", "{cut-cache.npz}", "--out", "{out}/c.pt",
                                      "--quiet"], "bad.pt"),
    ("calibrate --worse-weight -1", ["calibrate", "{bad.pt}", "--data", "{cut-cache.npz}", "--out", "{out}/c.pt",
                                     "--worse-weight", "-1"], "--worse-weight"),
]


def fill(text, root, out):
    """``text`` with ``{name}`` replaced by ``root/name`` (``{out}`` by the case's own folder)."""
    import re

    return re.sub(r"\{([^}]+)\}", lambda m: str(out if m.group(1) == "out" else root / m.group(1)), text)


@pytest.mark.parametrize("argv,needle", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_exit_code_2(bad, tmp_path, capsys, argv, needle):
    argv = [fill(a, bad, tmp_path) for a in argv]
    needle = fill(needle, bad, tmp_path)
    try:
        code = cli.main(argv)
    except SystemExit as e:  # argparse
        code = e.code
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    lines = err.splitlines()
    assert code == 2, f"exit code {code}; stderr {err!r}"
    assert len(lines) == 1, f"expected one line on stderr, got {lines}"
    assert lines[0].startswith(f"qtg {argv[0]}: error: ") or lines[0].startswith("qtg: error: "), lines[0]
    assert needle in lines[0], f"{needle!r} not in {lines[0]!r}"


def test_archive_members_are_named_in_errors(bad):
    """Item 14 at the function: the archive and the member, and any letter case of .bvh."""
    from qtg_export import dataset
    from qtg_runtime import bvh

    with pytest.raises(bvh.BVHError, match=r"badgzip\.tar\.xz:clips/a\.bvh\.gz: not a readable \.gz file"):
        list(dataset.iter_sources(bad / "badgzip.tar.xz"))
    with pytest.raises(bvh.BVHError, match=r"utf16\.tar\.xz:clips/b\.bvh: not a UTF-8 text file"):
        list(dataset.iter_sources(bad / "utf16.tar.xz"))
    with pytest.raises(ValueError, match=r"damaged\.tar\.xz: damaged archive"):
        list(dataset.iter_sources(bad / "damaged.tar.xz"))


def test_upper_case_and_bom_clips_are_read(tmp_path):
    from qtg_export import dataset

    (tmp_path / "A.BVH").write_bytes(b"\xef\xbb\xbf" + SMALL.encode())
    with tarfile.open(tmp_path / "x.tar.gz", "w:gz") as tar:
        data = gzip.compress(b"\xef\xbb\xbf" + SMALL.encode())
        info = tarfile.TarInfo("B.BVH.GZ")
        info.size = len(data)
        tar.addfile(info, io.BytesIO(data))
    for source in (tmp_path, tmp_path / "x.tar.gz"):
        [(name, loader)] = [s for s in dataset.iter_sources(source) if s[0].lower().endswith((".bvh", ".bvh.gz"))]
        assert loader().names == ["Hips", "Leg"], source
