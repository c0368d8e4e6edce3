"""The timing core (export/timing.py): call counts, pass order, thread setting."""

from threadpoolctl import threadpool_info

from qtg_export import timing


def test_time_calls_counts_rounds():
    calls = []
    t = timing.time_calls(lambda: calls.append(1), rounds=7, max_seconds=10, warmup_seconds=0)
    assert t.shape == (7,) and (t >= 0).all()
    assert len(calls) == 3 + 7  # 3 warm-up calls at least, then the timed ones


def test_warm_up_limits():
    calls = []
    timing.warm_up(lambda: calls.append(1), 0.0, min_calls=0)
    assert calls == []
    timing.warm_up(lambda: calls.append(1), 10.0, min_calls=0, max_calls=4)
    assert len(calls) == 4


def test_block_median_us():
    calls = []
    assert timing.block_median_us(lambda: calls.append(1), 5) >= 0 and len(calls) == 5


def test_pass_order_rotates_and_reverses():
    assert [timing.pass_order(3, k) for k in range(4)] == [[0, 1, 2], [0, 2, 1], [2, 0, 1], [2, 1, 0]]


def test_interleave_takes_turns_and_sets_up_once():
    log, setups = [], []

    def job(name):
        def setup():
            setups.append(name)
            return lambda: log.append(name)
        return timing.Job(name, setup)

    ticks = []
    times = timing.interleave([job("a"), job("b")], rounds=4, max_seconds=10, passes=2, settle_seconds=0,
                              warmup_seconds=0, progress=ticks.append)
    assert setups == ["a", "b"]
    assert [len(t) for t in times] == [2, 2] and all(len(x) == 2 for t in times for x in t)
    blocks = [n for i, n in enumerate(log) if i == 0 or log[i - 1] != n]
    assert blocks == ["a", "b", "a", "b"]  # pass 2: rotated by one (b, a), reversed (a, b)
    assert log.count("a") == log.count("b") == 2 * (3 + 2)
    assert ticks == ["pass 1/2: a", "pass 1/2: b", "pass 2/2: a", "pass 2/2: b"]


def test_threads_limits_blas_to_one_and_restores():
    before = [lib["num_threads"] for lib in threadpool_info()]
    with timing.threads(True):
        assert all(lib["num_threads"] == 1 for lib in threadpool_info())
    assert [lib["num_threads"] for lib in threadpool_info()] == before
    with timing.threads(False):
        assert [lib["num_threads"] for lib in threadpool_info()] == before


def test_machine_rates_are_positive():
    assert timing.sgemm_gflops(n=64, seconds=0.01) > 0
    assert 0 < timing.ufunc_call_us(n=8, calls=10, repeats=2) < 1e4
    assert isinstance(timing.describe_blas(timing.blas_info()), list)
