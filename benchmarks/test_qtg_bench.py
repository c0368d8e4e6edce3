"""``qtg bench`` itself: one short run end to end (not a timing benchmark)."""

import json

import numpy as np
import pytest

from benchutil import BATCHES  # noqa: F401  (the same module set-up as the benchmarks)
from qtg_export import bench, cli
from qtg_runtime import quat

pytest.importorskip("torch")
pytest.importorskip("onnxruntime")


def test_parse_batches():
    assert bench.parse_batches("1,64, 256") == [1, 64, 256]
    for bad in ("", "0", "1,x", "-3"):
        with pytest.raises(ValueError, match="--batch"):
            bench.parse_batches(bad)


def test_range():
    assert bench._range([158.04, 255.3, 201.0]) == "158-255"
    assert bench._range([15.66, 15.66]) == "15.7"
    assert bench._range([980.0, 16940.2]) == "980-16,940"


def test_measure_interleaves_the_engines():
    """Each engine is timed in `passes` blocks, the engines taking turns in a rotated
    order; a row gathers all its blocks' calls; setup runs once per engine and batch."""
    log, setups = [], []

    def engine(name):
        def setup(feed):
            setups.append((name, len(feed["past"])))
            return lambda: log.append(name)
        return bench.Engine(name, True, setup, macs=10)

    engines = [engine(n) for n in ("a", "b", "c")]
    inputs = bench.load_inputs(4, "sample")
    ticks = []
    rows = bench.measure(engines, inputs, [1, 2], rounds=6, max_seconds=10, settle_seconds=0, passes=3,
                         progress=ticks.append)
    assert sorted(setups) == [(n, b) for n in "abc" for b in (1, 2)]
    assert len(ticks) == 2 * 3 * 3 and "pass 3/3" in ticks[-1]
    assert [(r["engine"], r["batch"], r["rounds"], r["passes"], len(r["pass_medians_us"])) for r in rows] == \
        [(n, b, 6, 3, 3) for b in (1, 2) for n in "abc"]
    assert all(r["length"] is None and r["vs_onnxruntime"] is None for r in rows)
    # Block order, from the calls made: at least 3 warm-up + 2 timed calls per block.
    blocks = [n for i, n in enumerate(log) if i == 0 or log[i - 1] != n]
    assert blocks[:9] == ["a", "b", "c", "a", "c", "b", "c", "a", "b"]
    assert all(log.count(n) >= 2 * 3 * 5 for n in "abc")


def test_qtg_bench_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    rc = cli.main(["bench", "--batch", "1,3", "--rounds", "3", "--max-time", "0", "--data", "sample",
                   "--engines", "onnxruntime,baselines", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "| engine |" in text and "blas" in text and "one small NumPy call" in text
    doc = json.loads(out.read_text())
    assert doc["version"] == bench.JSON_VERSION
    assert 0 < doc["ufunc_call_us"] < 1000 and doc["sgemm_gflops_1thread"] > 0
    rows = doc["rows"]
    engines = {(r["engine"], r["threads"]) for r in rows}
    assert {("onnxruntime", "1"), ("onnxruntime", "default")} <= engines
    assert {r["batch"] for r in rows} == {1, 3}
    assert doc["lengths"] == [30] and {r["length"] for r in rows} == {30}
    macs = doc["model"]["macs_per_transition"]
    for r in rows:
        assert r["rounds"] >= 3 and r["passes"] == doc["passes"] == 3  # --rounds 3: one call per pass
        lo, hi = min(r["pass_medians_us"]), max(r["pass_medians_us"])
        assert lo <= r["median_us"] <= hi and r["pass_range"] == bench._range([lo, hi])
        assert r["per_transition_us"] == pytest.approx(r["median_us"] / r["batch"])
        assert r["budget_ratio"] == pytest.approx(r["median_us"] / r["batch"] / 330.0)
        if r["engine"] == "onnxruntime":
            assert r["vs_onnxruntime"] == 1.0
            assert r["gflops"] == pytest.approx(2 * macs * r["batch"] / (r["median_us"] * 1e3))


def test_engines_at_several_lengths():
    """--lengths: the NumPy engines and the baselines at each length (length= passed
    only when it is not the model's own); MACs counted at each length."""
    import qtg_runtime
    from qtg_export import exporter, ops

    model = qtg_runtime.load_model()
    T = model.transition_length
    feed = bench.load_inputs(2, "sample").batch(2)
    for n in (10, T):
        engines = bench.numpy_engines(model, 1, n) + bench.baseline_engines(n)
        assert [e.length for e in engines] == [n] * (10 if model.has_gate else 8)
        outputs = [e.setup(feed)() for e in engines]
        run, _, generate, _, no_feet, _ = outputs[:6]
        interpolation, inertialization = outputs[-2:]
        assert no_feet[1].shape == generate[1].shape
        assert run.shape == (2, n, model.pose_size)
        assert generate[1].shape == interpolation[1].shape == inertialization[1].shape == (2, n, model.num_joints, 4)
    # at the model's own length the runtime's methods are called as they are
    assert bench.methods.with_length(model.run, T, T) == model.run
    torch_macs = ops.macs_per_transition(exporter.torch_from_npz(model.path))[0]
    assert bench.macs_at(model.config, T) == torch_macs
    assert bench.macs_at(model.config, 10) < torch_macs < bench.macs_at(model.config, 60)


def test_lengths_need_the_runtime_argument():
    """A runtime without length= refuses other lengths with a clear error, and runs its own."""

    class OldModel:
        transition_length = 30

        def run(self, past, target):
            return "run"

        def generate_transition(self, past_root, past_rot, target_root, target_rot):
            return "generate"

    bench.check_lengths(OldModel(), [30])
    with pytest.raises(ValueError, match="--lengths 10,30: .*Model.run has no length= argument"):
        bench.check_lengths(OldModel(), [10, 30])
    assert bench.parse_lengths("10, 30,60") == [10, 30, 60]
    for bad in ("", "0", "ten"):
        with pytest.raises(ValueError, match="--lengths"):
            bench.parse_lengths(bad)


def test_qtg_bench_rejects_bad_arguments(capsys):
    assert cli.main(["bench", "--batch", "0"]) == 2
    assert "--batch" in capsys.readouterr().err
    assert cli.main(["bench", "--engines", "gpu"]) == 2
    assert "--engines" in capsys.readouterr().err
    assert cli.main(["bench", "--passes", "0"]) == 2
    assert "--passes must be at least 1" in capsys.readouterr().err
    assert cli.main(["bench", "--model", "/nonexistent/x.npz"]) == 2
    assert cli.main(["bench", "--lengths", "10,x"]) == 2
    assert "--lengths" in capsys.readouterr().err


def test_profile_script_stages_and_call_counts(runtime_model, feeds):
    """benchmarks/profile_runtime.py still fits the runtime's stage functions."""
    import profile_runtime

    f = feeds[1]
    gen = lambda: runtime_model.generate_transition(f["past_root"], f["past_rot"], f["target_root"], f["target_rot"])  # noqa: E731
    med, arrays = profile_runtime.profile_stages(runtime_model, gen, rounds=3)
    assert {"total", "_to_model_space", "_run_fast", "_recurrence", "_to_world", "_workspace"} <= set(med)
    for k in ("_to_model_space", "_run_fast", "_to_world"):
        assert (arrays[k] <= arrays["total"]).all()
    assert (arrays["_recurrence"] <= arrays["_run_fast"]).all()
    counts, loop = profile_runtime.count_numpy_calls(runtime_model, gen)
    T = runtime_model.transition_length
    assert loop["matmul"] + loop["dot"] >= T - 1 and sum(counts.values()) > sum(loop.values())
    rows = profile_runtime.op_rows(runtime_model, 1, loop)
    M = runtime_model._fold_of(runtime_model.transition_length).M
    assert rows[0][1] == f"(1, {M.shape[0]}) @ ({M.shape[0]}, {M.shape[1]})" and rows[0][3] == loop["dot"] + loop["matmul"]
    assert all(us > 0 for _, _, us, _ in rows)
    # the wrappers are gone again
    from qtg_runtime import model as rt
    assert isinstance(np.add, np.ufunc) and rt._recurrence.__name__ == "_recurrence"
    assert "_context" not in vars(runtime_model)


def test_size_sweep_sizes_and_json(tmp_path, capsys):
    """benchmarks/size_sweep.py: its --sizes parser, and one tiny size end to end."""
    import argparse

    import size_sweep

    assert size_sweep._sizes("48-192-64,32-128-64") == [(48, 192, 64), (32, 128, 64)]
    for bad in ("", "48-192", "48-192-x", "48-0-64"):
        with pytest.raises(argparse.ArgumentTypeError, match="latent-hidden-gru"):
            size_sweep._sizes(bad)
    out = tmp_path / "sweep.json"
    assert size_sweep.main(["--rounds", "10", "--sizes", "8-16-8", "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())
    assert (row["latent"], row["hidden"], row["gru"]) == (8, 16, 8)
    assert row["qtg_macs"] < row["rtn_macs"] and row["run_us"] > 0 and row["generate_us"] > 0
    assert "    8     16    8" in capsys.readouterr().out


def test_pair_models_script(tmp_path, capsys):
    """benchmarks/pair_models.py: two weight files timed in turns; a missing file is refused."""
    import pair_models

    from qtg_runtime import model as runtime_model

    shipped = runtime_model.default_path()
    assert pair_models.main([str(shipped), str(shipped), "--rounds", "2", "--turns", "1"]) == 0
    out = capsys.readouterr().out
    assert out.count("generate, no feet") == 2 and out.count(" us over 1 turns") == 6
    with pytest.raises(SystemExit):
        pair_models.main([str(tmp_path / "missing.npz")])
    assert "missing.npz: no such weight file" in capsys.readouterr().err
    (tmp_path / "bad.npz").write_text("not a model")
    with pytest.raises(SystemExit):
        pair_models.main([str(tmp_path / "bad.npz")])
    assert "bad.npz: not a QTG weight file" in capsys.readouterr().err


def check_one_line_errors(main, shipped, cache, tmp_path, capsys):
    """An experiment script (transformed_windows.parse's command line) refuses a missing model
    and an empty split with one-line errors."""
    for args, message in (([str(tmp_path / "missing.npz"), "--data", str(cache)], "missing.npz: no such file"),
                          ([shipped, "--data", str(cache), "--split", "nope"], "no clips in split 'nope'")):
        with pytest.raises(SystemExit):
            main(args)
        assert message in capsys.readouterr().err


def test_transformed_windows_script(sample_cache, tmp_path, capsys):
    """benchmarks/transformed_windows.py: the shipped model on the sample clips' test windows,
    each transformation a row; bad arguments are one-line errors."""
    import transformed_windows

    from qtg_runtime import model as runtime_model

    shipped = str(runtime_model.default_path())
    assert transformed_windows.main([shipped, "--data", str(sample_cache), "--lengths", "10", "--windows", "8"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ") and "| 10 |" in line]
    assert [r.split(" | ")[0][2:] for r in rows] == list(transformed_windows.TRANSFORMS)
    for row in rows:  # interpolation's cm, then the model's cm · ratio · worse, each printed to 0.01
        interp, cell = row.split(" | ")[2:4]
        interp, cm, ratio = float(interp), float(cell.split(" · ")[0]), float(cell.split(" · ")[1].rstrip("×"))
        assert interp > 0
        # The printed ratio is the ratio of the two errors: as far from cm / interp as the three roundings
        # (half a unit of the last place each) can put it, and no further.
        rounding = 0.005 / interp + cm * 0.005 / interp ** 2 + 0.005
        assert abs(cm / interp - ratio) <= rounding + 1e-9, (row, cm / interp, ratio, rounding)
    check_one_line_errors(transformed_windows.main, shipped, sample_cache, tmp_path, capsys)


def test_novel_motion_script(sample_cache, tmp_path, capsys):
    """benchmarks/novel_motion.py: the shipped model on the sample clips' test windows, each
    probe a row; a probe changes the windows (none does not); bad arguments are one-line errors."""
    import novel_motion

    from qtg_export import dataset
    from qtg_runtime import model as runtime_model

    shipped = str(runtime_model.default_path())
    assert novel_motion.main([shipped, "--data", str(sample_cache), "--lengths", "10", "--windows", "8"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ") and "| 10 |" in line]
    assert [r.split(" | ")[0][2:] for r in rows] == list(novel_motion.PROBES)
    for row in rows:  # interpolation's cm, then the model's ratio · worse · gate
        interp, cell = row.split(" | ")[2:4]
        ratio, worse, gate = cell.split(" · ")
        assert float(interp) > 0 and float(ratio.rstrip("×")) > 0 and 0 <= float(worse.rstrip("%")) <= 100
        assert 0 < float(gate.rstrip(" |")) <= 1
    ds = dataset.load(sample_cache)
    rot = ds.world_windows(ds.window_index("test", 10, 10)[:3], 10)[1]
    rng = np.random.default_rng(0)
    assert np.array_equal(novel_motion.apply(rot, ds.joint_names, novel_motion.PROBES["none"], ds.fps, rng), rot)
    bent = novel_motion.apply(rot, ds.joint_names, novel_motion.PROBES["hunched"], ds.fps, rng)
    spine = ds.joint_names.index("Spine")
    turn = quat.inv_mul(rot[..., spine, :], bent[..., spine, :])  # rot * q: the same q on every frame
    assert np.allclose(np.abs(turn[..., 0]), np.cos(np.deg2rad(25) / 2)) and np.allclose(np.abs(turn[..., 1]), np.sin(np.deg2rad(25) / 2))
    untouched = [j for j, n in enumerate(ds.joint_names) if n not in ("Spine", "Chest")]
    assert np.array_equal(bent[..., untouched, :], rot[..., untouched, :])
    check_one_line_errors(novel_motion.main, shipped, sample_cache, tmp_path, capsys)
    with pytest.raises(ValueError, match="this cache has no 'Spine'"):
        novel_motion.apply(rot, [f"j{k}" for k in range(len(ds.joint_names))], novel_motion.PROBES["hunched"], ds.fps, rng)


def test_swing_script(tmp_path, capsys):
    """benchmarks/swing.py: a short continuous series and a pause comparison."""
    import swing

    out = tmp_path / "swing.json"
    assert swing.main(["--seconds", "0", "--block", "3", "--json", str(out)]) == 0
    res = json.loads(out.read_text())["results"]["continuous"]
    assert res["blocks"] >= 1 and 0 < res["min"] <= res["median"] <= res["max"]
    calls = []
    got = swing.pauses(lambda: calls.append(1), blocks=8, calls=2, pause=0.0, warmup=0.0)
    assert [len(got["sleep"]), len(got["busy"])] == [4, 4] and len(calls) >= 16
    assert swing.main(["--call", "generate", "--pauses", "--seconds", "0", "--block", "2"]) == 0
    assert "sleep" in capsys.readouterr().out
    assert swing.main(["--batch", "3", "--default-threads", "--seconds", "0", "--block", "2"]) == 0
    assert "batch 3, default threads" in capsys.readouterr().out
    side = swing.neighbour(blocks=2, n=1000, calls=3, seconds=0.3)
    assert [len(side["alone"]), len(side["beside a spinner"])] == [2, 2] and min(side["alone"]) > 0
    with pytest.raises(SystemExit):
        swing.main(["--pauses", "--neighbour"])


def test_summarize_runs(tmp_path, capsys):
    """benchmarks/summarize_runs.py: the goal figures and counts of qtg bench JSON files."""
    import summarize_runs

    def doc(run, gen, ort1, run256, gen256, ort256, when):
        rows = [dict(engine="numpy run", threads="1", batch=1, median_us=run),
                dict(engine="numpy generate", threads="1", batch=1, median_us=gen),
                dict(engine="onnxruntime", threads="1", batch=1, median_us=ort1),
                dict(engine="numpy run", threads="default", batch=256, median_us=run256),
                dict(engine="numpy generate", threads="default", batch=256, median_us=gen256),
                dict(engine="onnxruntime", threads="default", batch=256, median_us=ort256)]
        return dict(time=when, ufunc_call_us=0.3, rows=rows)

    a, b = doc(150, 300, 500, 10.0, 20.0, 12.0, "2026-12-13T12:00:00"), doc(250, 340, 400, 12.0, 15.0, 12.0, "2026-12-13T12:30:00")
    s = summarize_runs.summarize(a)
    assert s["run_vs_ort"] == pytest.approx(0.3) and s["generate_tput"] == pytest.approx(0.6) and s["big"] == 256
    paths = []
    for i, d in enumerate((a, b)):
        paths.append(tmp_path / f"{i}.json")
        paths[-1].write_text(json.dumps(d))
    assert summarize_runs.main([str(p) for p in paths]) == 0
    out = capsys.readouterr().out
    assert "| 12:00 | 0.30 | 150 | 300 | 500 | 0.30 | 0.60 | 1.20 | 0.60 |" in out
    assert "| **median of 2** | | **200** | **320** |" in out
    assert "| `model.run` batch 1 ≤ 200 µs | 200 | 1 of 2 |" in out
    assert "default threads ≥ 0.8 | 0.70 | 1 of 2 |" in out  # generate: 0.6 and 0.8
    with pytest.raises(ValueError, match="no rows"):
        summarize_runs.summarize(dict(rows=[]))
    with pytest.raises(ValueError, match="no row 'numpy generate'"):
        summarize_runs.summarize(dict(rows=a["rows"][:1]))
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(SystemExit):
        summarize_runs.main([str(tmp_path / "bad.json")])
    assert "bad.json: no rows" in capsys.readouterr().err
