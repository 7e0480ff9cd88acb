"""Windows of an exposure: timestamps (eqs. 3-4), slicing, padding to buckets, seeded cap, and
one compiled program per bucket."""

import equinox as eqx
import jax.random as jr
import numpy as np
import pytest

from jaxdeblur._errors import InputError
from jaxdeblur._events import Events
from jaxdeblur._windows import bucket_length, make_windows, window_times


def _events(n=5000, t0=0.0, t1=0.04, seed=0, size=(64, 48), even=False):
    rng = np.random.default_rng(seed)
    t = t0 + (np.arange(n) + 0.5) * (t1 - t0) / n if even else np.sort(rng.uniform(t0, t1, n))
    return Events(rng.integers(0, size[0], n), rng.integers(0, size[1], n), t,
                  rng.choice([-1, 1], n), size)


def test_window_times_are_the_papers():
    t = window_times(1.0, 1.04, 4)
    np.testing.assert_allclose(t, 1.0 + (np.arange(4) + 0.5) * 0.01, rtol=0, atol=1e-15)
    assert t.dtype == np.float64


def test_bucket_lengths():
    assert [bucket_length(n) for n in (1, 256, 257, 384, 385, 512, 513, 700, 1000)] == [
        256, 256, 384, 384, 512, 512, 768, 768, 1024]
    for n in (300, 5000, 123457):
        b = bucket_length(n)
        assert n <= b <= 1.5 * n + 1
    assert bucket_length(10, min_length=64) == 64


def test_make_windows_slices_and_normalises_time():
    ev = _events()
    win, info = make_windows(ev, 0.0, 0.04, n_windows=4)
    D = 0.01
    np.testing.assert_allclose(info.times, window_times(0.0, 0.04, 4))
    assert info.length == pytest.approx(D) and info.spacing == pytest.approx(D)
    for i in range(4):
        lo, hi = np.searchsorted(ev.t, [info.times[i] - D / 2, info.times[i] + D / 2])
        k = hi - lo
        assert win.count[i] == k == info.available[i]
        np.testing.assert_array_equal(win.x[i, :k], ev.x[lo:hi])
        np.testing.assert_array_equal(win.y[i, :k], ev.y[lo:hi])
        np.testing.assert_array_equal(win.p[i, :k], ev.p[lo:hi])
        np.testing.assert_allclose(win.s[i, :k], (ev.t[lo:hi] - info.times[i]) / D, atol=1e-6)
        assert win.s[i, :k].min() >= -0.5 and win.s[i, :k].max() < 0.5
        assert np.all(win.p[i, k:] == 0)  # padding votes nothing
    assert win.length == bucket_length(int(win.count.max()))
    assert win.x.dtype == np.float32 and win.sensor_size == (64, 48)


def test_overlapping_windows_reach_past_the_exposure():
    ev = _events(t0=-0.01, t1=0.05)
    win, info = make_windows(ev, 0.0, 0.04, n_windows=4, window_length=2.0)
    assert info.length == pytest.approx(0.02)
    first = ev.t[(ev.t >= info.times[0] - 0.01) & (ev.t < info.times[0] + 0.01)]
    assert win.count[0] == len(first) and first.min() < 0.0  # events before t_begin are used


def test_cap_is_a_seeded_uniform_subset():
    ev = _events(n=20000)
    a, _ = make_windows(ev, 0.0, 0.04, n_windows=4, max_events=1000, seed=3)
    b, _ = make_windows(ev, 0.0, 0.04, n_windows=4, max_events=1000, seed=3)
    c, _ = make_windows(ev, 0.0, 0.04, n_windows=4, max_events=1000, seed=4)
    full, info = make_windows(ev, 0.0, 0.04, n_windows=4)
    assert np.all(a.count == 1000) and a.length == 1024
    np.testing.assert_array_equal(a.s, b.s)  # same seed, same subset
    assert not np.array_equal(a.s, c.s)
    for i in range(4):
        # A subset of the window's events, in time order, spread over the whole window.
        assert np.all(np.isin(a.s[i, :1000], full.s[i, : full.count[i]]))
        assert np.all(np.diff(a.s[i, :1000]) >= 0)
        assert a.s[i, :1000].min() < -0.45 and a.s[i, :1000].max() > 0.45
    assert np.all(info.available > 1000)


def test_bad_windowing_arguments():
    ev = _events()
    with pytest.raises(InputError, match="t_end > t_begin"):
        make_windows(ev, 0.04, 0.0, n_windows=4)
    with pytest.raises(InputError, match="n_windows"):
        make_windows(ev, 0.0, 0.04, n_windows=0)
    with pytest.raises(InputError, match="max_events"):
        make_windows(ev, 0.0, 0.04, n_windows=2, max_events=0)


def test_one_compile_per_bucket():
    """Frames whose largest window falls in the same bucket reuse the compiled estimator."""
    from jaxdeblur._estimate import KernelConfig, estimate_windows

    cfg = KernelConfig(n_windows=4, max_displacement=8.0, max_steps=4, consistency=False)
    f = eqx.filter_jit(eqx.debug.assert_max_traces(estimate_windows, max_traces=1))
    key = jr.PRNGKey(0)
    lengths = []
    for n, seed in ((2400, 0), (2600, 1), (3000, 2)):  # 600..750 per window: bucket 768
        win, _ = make_windows(_events(n=n, seed=seed, even=True), 0.0, 0.04, n_windows=4)
        lengths.append(win.length)
        f(win, cfg, key)
    assert lengths == [768, 768, 768]
    win, _ = make_windows(_events(n=6000, seed=3, even=True), 0.0, 0.04, n_windows=4)
    assert win.length == 1536
    with pytest.raises(RuntimeError, match="traced"):  # a new bucket is a new program
        f(win, cfg, key)
