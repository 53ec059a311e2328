"""benchmarks/wander_collisions.py's escape phases on a trajectory whose answer is known."""

import numpy as np
import pytest

from benchmarks.wander_collisions import escape_phases, escape_summary

DT = 0.05


def _episode():
    """4 s still (cruise acting), 1 s backing 0.2 m along -x, 1 s turning in place, then
    cruising along +y at 0.02 m per step; then a second jam, escaped by cruising alone."""
    xy = [(0.0, 0.0)] * 80
    xy += [(-0.01 * k, 0.0) for k in range(1, 21)]
    xy += [(-0.2, 0.0)] * 20
    xy += [(-0.2, 0.02 * k) for k in range(1, 61)]  # to y = 1.2
    acting = ["cruise"] * 80 + ["back"] * 20 + ["turn/1"] * 20 + ["cruise"] * 60
    y0 = 1.2
    xy += [(-0.2, y0)] * 70 + [(-0.2, y0 + 0.02 * k) for k in range(1, 41)]
    acting += ["cruise"] * 110
    v = np.where(np.array(acting) == "back", -0.4, 0.3)
    return np.array(xy), np.zeros(len(xy), dtype=bool), acting, v


def test_escape_phases_split_an_escape_into_notice_back_turn_and_drive_away():
    xy, stalled, acting, v = _episode()
    first, second = escape_phases(xy, stalled, acting, v, DT)
    # onset 0 (3 s within 0.15 m from the start); escaped at the first step more than 0.5 m from
    # (0, 0): y = 0.46 at (-0.2, y), the 23rd cruising step, index 142
    assert first["t"] == 0 and first["T"] == pytest.approx(142 * DT)
    assert not first["cruise_only"]
    assert first["to_back"] == pytest.approx(80 * DT)
    assert first["back"] == pytest.approx(20 * DT) and first["turn"] == pytest.approx(20 * DT)
    assert first["drive"] == pytest.approx(22 * DT) and first["v_drive"] == pytest.approx(0.3)
    # the second: stopped at index 180 (y = 1.2); the 3-s window first holds from index 172
    # (y = 1.06, 0.14 m before), the onset and anchor; out beyond y = 1.56 at the 19th step
    # after the stop (index 249 + 19)
    assert second["cruise_only"] and second["t"] == 172
    assert second["T"] == pytest.approx((268 - 172) * DT)
    assert "drive" not in second


def test_escape_summary_medians_and_the_share_escaped_by_cruising_alone():
    xy, stalled, acting, v = _episode()
    s = escape_summary(escape_phases(xy, stalled, acting, v, DT))
    assert s["n"] == 2 and s["cruise_only_share"] == pytest.approx(0.5)
    assert s["cruise_only_median"] == pytest.approx(96 * DT)
    assert s["escaping_median"] == pytest.approx(142 * DT)
    assert s["median"] == pytest.approx((142 + 96) / 2 * DT)
    empty = escape_summary([])
    assert empty["n"] == 0 and empty["median"] is None and empty["cruise_only_share"] is None
