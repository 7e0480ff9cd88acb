import jax
import numpy as np
import pytest

from jaxdeblur import Events, InputError, UnsortedEventsWarning


def test_fields_are_normalised_to_the_contract():
    ev = Events([3, 1], [0, 2], [0.5, 0.75], [0, 1], sensor_size=(4, 3))
    assert ev.x.dtype == np.int32 and ev.y.dtype == np.int32
    assert ev.t.dtype == np.float64
    np.testing.assert_array_equal(ev.p, [-1, 1])  # 0/1 -> -1/+1
    assert ev.sensor_size == (4, 3) and (ev.width, ev.height) == (4, 3)
    assert len(ev) == 2


@pytest.mark.parametrize("p", [[True, False, True], [1, -1, 1], [1.0, 0.0, 1.0]])
def test_accepted_polarity_encodings(p):
    ev = Events([0, 1, 2], [0, 0, 0], [0.0, 1.0, 2.0], p, sensor_size=(3, 1))
    np.testing.assert_array_equal(ev.p, [1, -1, 1])


def test_sensor_size_inferred_from_coordinates():
    assert Events([0, 9], [4, 0], [0.0, 1.0], [1, 1]).sensor_size == (10, 5)


def test_unsorted_timestamps_are_sorted_stably_with_a_warning():
    with pytest.warns(UnsortedEventsWarning):
        ev = Events([0, 1, 2, 3], [0, 0, 0, 0], [0.2, 0.1, 0.2, 0.0], [1, 1, -1, 1], sensor_size=(4, 1))
    np.testing.assert_array_equal(ev.t, [0.0, 0.1, 0.2, 0.2])
    np.testing.assert_array_equal(ev.x, [3, 1, 0, 2])  # ties keep their order
    with pytest.raises(InputError, match="not sorted"):
        Events([0, 1], [0, 0], [1.0, 0.0], [1, 1], sensor_size=(2, 1), sort=False)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(x=[0, 5], y=[0, 0], t=[0.0, 1.0], p=[1, 1], sensor_size=(4, 4)), "outside the 4x4 sensor"),
        (dict(x=[0, -1], y=[0, 0], t=[0.0, 1.0], p=[1, 1], sensor_size=(4, 4)), "outside the 4x4 sensor"),
        (dict(x=[0, 1], y=[0, 0], t=[0.0, np.nan], p=[1, 1], sensor_size=(4, 4)), "t contains NaN or inf"),
        (dict(x=[0.0, np.inf], y=[0, 0], t=[0.0, 1.0], p=[1, 1], sensor_size=(4, 4)), "x contains NaN or inf"),
        (dict(x=[0, 1], y=[0, 0], t=[0.0, 1.0], p=[1, 2], sensor_size=(4, 4)), "polarity values must be"),
        (dict(x=[0, 1], y=[0, 0], t=[0.0, 1.0], p=[1, np.nan], sensor_size=(4, 4)), "polarity contains NaN"),
        (dict(x=[0, 1], y=[0], t=[0.0, 1.0], p=[1, 1], sensor_size=(4, 4)), "1-D arrays of one length"),
        (dict(x=[0.5, 1], y=[0, 0], t=[0.0, 1.0], p=[1, 1], sensor_size=(4, 4)), "whole pixel coordinates"),
        (dict(x=[], y=[], t=[], p=[]), "sensor size is needed"),
    ],
)
def test_bad_events_are_refused_with_a_clear_message(kwargs, message):
    with pytest.raises(InputError, match=message) as info:
        Events(**kwargs, source="file.npz")
    assert str(info.value).startswith("file.npz: ") and "\n" not in str(info.value)


def test_time_slice_is_half_open_and_keeps_the_sensor():
    ev = Events([0, 1, 2, 3], [0, 0, 0, 0], [0.0, 0.1, 0.2, 0.3], [1, 1, 1, 1], sensor_size=(8, 2))
    s = ev.time_slice(0.1, 0.3)
    np.testing.assert_array_equal(s.t, [0.1, 0.2])
    assert s.sensor_size == (8, 2) and len(ev.time_slice(5.0, 6.0)) == 0


def test_events_is_a_pytree_with_static_sensor_size():
    ev = Events([0, 1], [0, 1], [0.0, 1.0], [1, -1], sensor_size=(2, 2))
    leaves, treedef = jax.tree_util.tree_flatten(ev)
    assert len(leaves) == 4
    rebuilt = jax.tree_util.tree_unflatten(treedef, leaves)
    assert rebuilt.sensor_size == (2, 2)
    np.testing.assert_array_equal(rebuilt.t, ev.t)


@pytest.mark.parametrize("time_sorted", [True, False])
def test_pixel_order_groups_by_pixel_and_polarity_in_time_order(time_sorted):
    """`pixel_order` against numpy's lexsort by (pixel and polarity, time), with tied times and
    keys needing two and three 16-bit digits (a DAVIS346 and a 40k x 40k sensor)."""
    from jaxdeblur._events import pixel_order

    rng = np.random.default_rng(0)
    for n, (w, h) in ((20_000, (346, 260)), (3_000, (40_000, 40_000))):
        x, y = rng.integers(0, w, n), rng.integers(0, h, n)
        p = rng.choice([-1, 1], n)
        t = np.round(rng.uniform(0.0, 0.01, n), 5)  # 10 us steps: many ties
        if time_sorted:
            t = np.sort(t)
        order, keys, times = pixel_order(x, y, t, p, w)
        key = (y.astype(np.int64) * w + x) * 2 + (p > 0)
        ref = np.lexsort((t, key))
        np.testing.assert_array_equal(order, ref)
        np.testing.assert_array_equal(keys, key[ref])
        np.testing.assert_array_equal(times, t[ref])
