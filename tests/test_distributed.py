"""Distributed training (torch.distributed, gloo on CPU): 2 processes at B/2 each make
the update of 1 process at B, through ``qtg train --nproc`` and through ``torchrun``;
the checkpoint is rank-independent (resume on any number of processes)."""

import json
import os
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")
dist = pytest.importorskip("torch.distributed")
if not dist.is_available():
    pytest.skip("torch.distributed is not available", allow_module_level=True)

from qtg_export import cli, distributed, train  # noqa: E402

# Full epochs of 3 steps (18 windows at stride 30, batch 8), all augmentations on.
TINY = ["--latent", "8", "--hidden", "16", "--gru", "8", "--batch", "8", "--stride", "30", "--val-max-windows", "8",
        "--threads", "1", "--lr", "1e-3", "--quiet"]


def relative_difference(a, b):
    """``|a - b| / |a|`` over all the weights of two state dicts."""
    num = sum(float((a[k].double() - b[k].double()).norm()) ** 2 for k in a) ** 0.5
    den = sum(float(a[k].double().norm()) ** 2 for k in a) ** 0.5
    return num / den


def run(data, out, *extra):
    assert cli.main(["train", "--data", str(data), "--out", str(out), *TINY, *extra]) == 0


@pytest.fixture(scope="module")
def one_process(sample_cache, tmp_path_factory):
    """A 1-process run of one epoch (3 steps) at batch 8."""
    out = tmp_path_factory.mktemp("one") / "run"
    run(sample_cache, out, "--epochs", "1")
    return out


def test_two_processes_at_half_the_batch_make_the_one_process_update(sample_cache, one_process, tmp_path):
    out = tmp_path / "two"
    run(sample_cache, out, "--epochs", "1", "--nproc", "2")
    one, two = train.load_checkpoint(one_process / "last.pt"), train.load_checkpoint(out / "last.pt")
    assert two["world_size"] == 2 and one["world_size"] == 1 and two["global_step"] == one["global_step"] == 3
    assert relative_difference(one["model"], two["model"]) < 1e-6
    start = train.model_from_checkpoint(one).state_dict()
    assert relative_difference(one["model"], {k: v * 0 for k, v in start.items()}) == 1.0  # (the measure is sane)
    # The log: one row, from rank 0 alone, the loss averaged over the ranks.
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    ref = json.loads((one_process / "log.jsonl").read_text())
    assert len(rows) == 1 and rows[0]["world_size"] == 2 and ref["world_size"] == 1
    assert abs(rows[0]["loss"] - ref["loss"]) < 1e-5 * abs(ref["loss"])
    assert abs(rows[0]["score"] - ref["score"]) < 1e-4


def test_torchrun_runs_the_entry_point_and_the_checkpoint_resumes_on_one_process(sample_cache, one_process, tmp_path):
    out = tmp_path / "torchrun"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           "-m", "qtg_export.train_entry", "--data", str(sample_cache), "--out", str(out), *TINY,
           "--epochs", "1", "--max-steps", "2"]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("best checkpoint") == 1  # rank 0 alone reports
    ckpt = train.load_checkpoint(out / "last.pt")
    assert ckpt["world_size"] == 2 and ckpt["global_step"] == 2 and ckpt["step_in_epoch"] == 2
    run(sample_cache, out, "--resume")  # the last step of the epoch on one process
    resumed = train.load_checkpoint(out / "last.pt")
    assert resumed["world_size"] == 1 and resumed["global_step"] == 3
    assert relative_difference(train.load_checkpoint(one_process / "last.pt")["model"], resumed["model"]) < 1e-6


def test_a_batch_the_processes_cannot_share_equally_is_refused(sample_cache, tmp_path, capsys):
    code = cli.main(["train", "--data", str(sample_cache), "--out", str(tmp_path / "odd"), *TINY, "--batch", "7",
                     "--nproc", "2"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--batch 7: not divisible by the 2 processes" in err[0]
    assert not (tmp_path / "odd").exists()


@pytest.mark.parametrize("extra, words", [
    (["--batch", "7"], ["--batch 7: not divisible by the 2 processes"]),
    (["--lengths", "9-3"], ["--lengths"]),
    (["--tempo", "1.2-0.8"], ["--tempo", "1.2-0.8"]),
    (["--augment", "mirror,flip"], ["--augment", "unknown ['flip']"]),
    (["--resume"], ["no checkpoint to resume"]),
    (["--init", "no-such.pt"], ["--init no-such.pt", "no such checkpoint"]),
])
def test_nproc_refuses_bad_options_before_any_worker_starts(sample_cache, tmp_path, capsys, monkeypatch, extra, words):
    """``qtg train --nproc N`` checks what train would refuse in its own process first: one
    line at once, no worker started (they would each report it, seconds later), nothing written."""
    monkeypatch.setattr(distributed, "launch", lambda *a, **k: pytest.fail("the workers were started"))
    out = tmp_path / "never"
    code = cli.main(["train", "--data", str(sample_cache), "--out", str(out), *TINY, "--nproc", "2", *extra])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(w in err[0] for w in words), err
    assert not out.exists()


def test_nproc_refuses_a_folder_holding_a_run_before_any_worker_starts(sample_cache, one_process, capsys, monkeypatch):
    monkeypatch.setattr(distributed, "launch", lambda *a, **k: pytest.fail("the workers were started"))
    before = sorted(os.listdir(one_process))
    code = cli.main(["train", "--data", str(sample_cache), "--out", str(one_process), *TINY, "--nproc", "2"])
    assert code == 2
    assert "already holds a run" in capsys.readouterr().err
    assert sorted(os.listdir(one_process)) == before


def test_world_from_the_torchrun_variables():
    assert distributed.from_environment({}) == distributed.World(0, 1, 0)
    w = distributed.from_environment({"RANK": "3", "WORLD_SIZE": "4", "LOCAL_RANK": "1"})
    assert (w.rank, w.size, w.local_rank, w.main) == (3, 4, 1, False)
    assert w.share(256) == slice(192, 256)
    assert [distributed.World(r, 4).share(8) for r in range(4)] == [slice(0, 2), slice(2, 4), slice(4, 6), slice(6, 8)]
    with pytest.raises(ValueError, match="RANK 4 is not in 0..WORLD_SIZE-1"):
        distributed.from_environment({"RANK": "4", "WORLD_SIZE": "4"})
    with pytest.raises(ValueError, match="whole numbers"):
        distributed.from_environment({"WORLD_SIZE": "two"})
    assert distributed.backend("cuda:1") == "nccl" and distributed.backend("cpu") == "gloo"


def test_sigterm_to_the_launcher_stops_every_process_with_a_checkpoint(sample_cache, tmp_path):
    import signal
    import threading
    import time

    out = tmp_path / "stopped"
    cmd = [sys.executable, "-m", "qtg_export.cli", "train", "--data", str(sample_cache), "--out", str(out),
           "--latent", "8", "--hidden", "16", "--gru", "8", "--batch", "2", "--stride", "1", "--val-max-windows", "8",
           "--threads", "1", "--epochs", "1", "--nproc", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, OMP_NUM_THREADS="1"))
    err = []
    threading.Thread(target=lambda: err.extend(iter(lambda: proc.stderr.read(1), "")), daemon=True).start()
    deadline = time.monotonic() + 180
    while "train qtg" not in "".join(err):  # rank 0's bar: the loop has started
        assert proc.poll() is None and time.monotonic() < deadline, "".join(err)
        time.sleep(0.05)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    try:  # wait, not communicate: the thread above reads stderr, and a read racing it could block past any timeout
        proc.wait(timeout=120)
    except subprocess.TimeoutExpired:
        subprocess.run(["pkill", "-KILL", "-P", str(proc.pid)])  # the ranks, then their launcher
        proc.kill()
        proc.wait()
        pytest.fail("qtg train --nproc 2 did not stop within 120 s of SIGTERM: " + "".join(err)[-3000:])
    stdout = proc.stdout.read()
    assert proc.returncode == 0, "".join(err)[-3000:]
    assert f"stopped by signal {int(signal.SIGTERM)}" in stdout and stdout.count("stopped by signal") == 1
    ckpt = train.load_checkpoint(out / "last.pt")
    assert ckpt["world_size"] == 2 and ckpt["epoch"] == 0 and ckpt["step_in_epoch"] == ckpt["global_step"] >= 1
