"""``qtg train`` end to end from the command line (issue 14): a finished run is refused
without --resume or --force, --resume --epochs extends, Ctrl-C / SIGTERM leave a
checkpoint that resumes mid-epoch exactly, a damaged last.pt and a cache of another
skeleton are one-line errors."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from qtg_export import cli, dataset, train  # noqa: E402

TINY = ["--latent", "8", "--hidden", "16", "--gru", "8", "--batch", "8", "--stride", "30", "--val-max-windows", "8",
        "--threads", "1", "--quiet"]  # 18 windows at stride 30: 3 steps an epoch


def qtg_train(capsys, data, out, *extra):
    """``(exit code, stdout, stderr)`` of ``qtg train`` in this process (an option argparse
    refuses exits with code 2 too)."""
    try:
        code = cli.main(["train", "--data", str(data), "--out", str(out), *TINY, *extra])
    except SystemExit as e:
        code = e.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def one_line_error(err, *words):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and lines[0].startswith("qtg train: error: ")
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def log_rows(out):
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


def weights(path):
    return train.load_checkpoint(path)["model"]


@pytest.fixture
def finished(sample_cache, tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, _ = qtg_train(capsys, sample_cache, out, "--epochs", "1")
    assert code == 0 and "best checkpoint" in stdout
    return out


def test_a_finished_run_is_refused_without_resume_or_force(sample_cache, finished, capsys):
    before = {n: (finished / n).read_bytes() for n in ("last.pt", "best.pt", "log.jsonl")}
    code, _, err = qtg_train(capsys, sample_cache, finished, "--epochs", "1")
    assert code == 2
    one_line_error(err, str(finished), "already holds a run", "--resume", "--force")
    assert {n: (finished / n).read_bytes() for n in before} == before  # nothing touched
    code, _, _ = qtg_train(capsys, sample_cache, finished, "--epochs", "1", "--force", "--seed", "1")
    assert code == 0
    assert [r["epoch"] for r in log_rows(finished)] == [1], "--force starts over: a fresh log"
    assert (finished / "last.pt").read_bytes() != before["last.pt"]


def test_resume_with_more_epochs_extends_the_run(sample_cache, finished, capsys):
    code, _, _ = qtg_train(capsys, sample_cache, finished, "--resume", "--epochs", "3")
    assert code == 0
    rows = log_rows(finished)
    assert [r["epoch"] for r in rows] == [1, 2, 3] and [r["step"] for r in rows] == [3, 6, 9]
    ckpt = train.load_checkpoint(finished / "last.pt")
    assert ckpt["epoch"] == 3 and ckpt["args"]["epochs"] == 3
    code, _, err = qtg_train(capsys, sample_cache, finished, "--resume", "--epochs", "2")
    assert code == 2
    one_line_error(err, "--epochs 2", "already done 3 epochs")
    code, _, err = qtg_train(capsys, sample_cache, finished, "--resume", "--lr", "0.5")
    assert code == 2
    one_line_error(err, "--lr", "differ")


def test_extending_equals_training_that_long_from_the_start(sample_cache, finished, tmp_path, capsys):
    # Without a learning-rate decay, epochs 1 + 1 are epochs 2 exactly (weights, random state).
    code, _, _ = qtg_train(capsys, sample_cache, finished, "--resume", "--epochs", "2")
    assert code == 0
    straight = tmp_path / "straight"
    assert qtg_train(capsys, sample_cache, straight, "--epochs", "2")[0] == 0
    a, b = weights(finished / "last.pt"), weights(straight / "last.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)


def _start(data, out, *extra):
    """A ``qtg train`` subprocess with a progress bar (on stderr) and a long first epoch."""
    cmd = [sys.executable, "-m", "qtg_export.cli", "train", "--data", str(data), "--out", str(out),
           "--latent", "8", "--hidden", "16", "--gru", "8", "--batch", "2", "--stride", "1",
           "--val-max-windows", "8", "--threads", "1", "--epochs", "1", *extra]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    err = []
    reader = threading.Thread(target=lambda: err.extend(iter(lambda: proc.stderr.read(1), "")), daemon=True)
    reader.start()
    deadline = time.monotonic() + 120
    while "train qtg" not in "".join(err):  # the bar appears when the loop starts
        assert proc.poll() is None and time.monotonic() < deadline, "".join(err)
        time.sleep(0.05)
    time.sleep(1.0)  # a few steps
    return proc, err, reader


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_in_the_first_epoch_leaves_a_checkpoint_that_resumes_mid_epoch_exactly(sample_cache, tmp_path,
                                                                                       capsys, sig):
    out = tmp_path / "stopped"
    proc, err, reader = _start(sample_cache, out)
    proc.send_signal(sig)
    stdout, _ = proc.communicate(timeout=120)
    reader.join(timeout=5)
    assert proc.returncode == 0, "".join(err)
    assert f"stopped by signal {int(sig)}" in stdout and "--resume" in stdout
    ckpt = train.load_checkpoint(out / "last.pt")
    steps_per_epoch = int(np.ceil(train.count_windows(dataset.load(sample_cache), "train", 1) / 2))
    assert ckpt["epoch"] == 0 and 1 <= ckpt["step_in_epoch"] == ckpt["global_step"] < steps_per_epoch - 3
    assert (out / "best.pt").exists() and not (out / "log.jsonl").exists()
    # Resume for 3 more steps, and compare with a run that never stopped.
    target = str(ckpt["global_step"] + 3)
    base = ["--latent", "8", "--hidden", "16", "--gru", "8", "--val-max-windows", "8", "--threads", "1", "--quiet"]
    assert cli.main(["train", "--data", str(sample_cache), "--out", str(out), "--resume", "--max-steps", target,
                     *base]) == 0
    straight = tmp_path / "straight"
    assert cli.main(["train", "--data", str(sample_cache), "--out", str(straight), "--batch", "2", "--stride", "1",
                     "--epochs", "1", "--max-steps", target, *base]) == 0
    capsys.readouterr()
    resumed = train.load_checkpoint(out / "last.pt")
    assert resumed["global_step"] == int(target) and resumed["step_in_epoch"] == int(target)
    a, b = weights(out / "last.pt"), weights(straight / "last.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_damaged_last_checkpoint_is_one_line_naming_it(sample_cache, finished, capsys):
    last = finished / "last.pt"
    raw = last.read_bytes()
    flipped = bytearray(raw)
    flipped[len(raw) // 2:len(raw) // 2 + 64] = bytes(64)
    for damage in (raw[: len(raw) // 3], bytes(flipped), b"not a checkpoint", b""):
        last.write_bytes(damage)
        code, _, err = qtg_train(capsys, sample_cache, finished, "--resume", "--epochs", "2")
        assert code == 2
        one_line_error(err, str(last))


def test_a_checkpoint_of_other_contents_is_one_line_naming_it(sample_cache, finished, capsys):
    last = finished / "last.pt"
    for obj in ([1, 2, 3], {"version": 1}, {"version": 101, "args": {}}):
        torch.save(obj, last)
        code, _, err = qtg_train(capsys, sample_cache, finished, "--resume")
        assert code == 2
        one_line_error(err, str(last))


def test_resuming_on_a_cache_of_another_skeleton_is_one_line(sample_cache, sample_dir, finished, tmp_path, capsys):
    names = dataset.load(sample_cache).joint_names
    other = tmp_path / "other.npz"
    dataset.prepare(sample_dir, other, dataset.Config(joints=names[:13]), progress=False)  # no legs
    code, _, err = qtg_train(capsys, other, finished, "--resume", "--epochs", "2")
    assert code == 2
    one_line_error(err, str(finished / "last.pt"), "does not fit the data", str(other))


@pytest.mark.parametrize("option, value, words", [
    ("--batch", "0", ["--batch", "0"]), ("--epochs", "0", ["--epochs"]), ("--threads", "0", ["--threads"]),
    ("--stride", "0", ["--stride"]), ("--lengths", "9-3", ["--lengths"]), ("--nproc", "0", ["--nproc"]),
    ("--device", "tpu", ["--device", "cpu or cuda"]), ("--augment", "flip", ["--augment"]),
])
def test_bad_training_options_are_one_line_and_leave_no_folder(sample_cache, tmp_path, capsys, option, value, words):
    out = tmp_path / "never"
    code, _, err = qtg_train(capsys, sample_cache, out, option, value)
    assert code == 2
    one_line_error(err, *words)
    assert not out.exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present")
def test_device_cuda_without_a_gpu_is_a_clear_error(sample_cache, tmp_path, capsys):
    code, _, err = qtg_train(capsys, sample_cache, tmp_path / "gpu", "--device", "cuda")
    assert code == 2
    one_line_error(err, "--device cuda", "no CUDA device")


def test_device_cpu_named_is_the_default_path(sample_cache, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert qtg_train(capsys, sample_cache, a, "--max-steps", "2")[0] == 0
    assert qtg_train(capsys, sample_cache, b, "--max-steps", "2", "--device", "cpu")[0] == 0
    wa, wb = weights(a / "last.pt"), weights(b / "last.pt")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_out_never_holds_an_input_and_is_a_folder(sample_cache, tmp_path, capsys):
    """Audit findings 5 and 21: ``--force --init DIR/best.pt --out DIR`` deleted the
    checkpoint it was to start from; an --out that is a file gave ``[Errno 17] File exists``."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "best.pt").write_bytes(b"the checkpoint to fine-tune")
    code, _, err = qtg_train(capsys, sample_cache, run, "--force", "--init", str(run / "best.pt"))
    assert code == 2
    one_line_error(err, f"--out {run} holds --init {run / 'best.pt'}, an input")
    assert (run / "best.pt").read_bytes() == b"the checkpoint to fine-tune"
    data = run / "cache.npz"
    data.write_bytes(sample_cache.read_bytes())
    code, _, err = qtg_train(capsys, data, run, "--force")
    assert code == 2
    one_line_error(err, f"--out {run} holds --data {data}, an input")
    assert sorted(p.name for p in run.iterdir()) == ["best.pt", "cache.npz"]
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    code, _, err = qtg_train(capsys, sample_cache, afile)
    assert code == 2
    one_line_error(err, f"--out {afile} is a file; --out must be a folder")
    assert afile.read_text() == "not a folder"
