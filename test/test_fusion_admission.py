"""The fusion core's admission checks and per-UAV budgets (atr_ros.core.fusion.admission,
common.capped) with hand-made frames: what each rule refuses, that a refused frame changes
nothing but the counters, and that one UAV's flood prunes only its own targets."""
from __future__ import annotations

import numpy as np
import pytest
from test_fusion_helpers import CLASSES, hand_params, make_detections, thesis_ch5_frames

from atr_ros.core.fusion import Refused, make_fuser, namespace_allowed
from atr_ros.core.records import DETECTION_DTYPE

SEC = 1_000_000_000
NOW = 1_800_000_000 * SEC
RNG = np.random.default_rng(3)


def fused_ch5(params=None, method="evidence"):
    f = make_fuser(method, params or hand_params(), CLASSES)
    for stamp, dets, view in thesis_ch5_frames(stamp0_ns=NOW):
        f.add_frame("/uav1", stamp, dets, view, clock_ns=stamp)
    f.flush()
    return f, f.fused()


def test_a_frame_from_2038_is_refused_and_moves_nothing():
    f, before = fused_ch5()
    time_ns = f.time_ns
    for source in ("/uav1", "/uav2"):           # the UAV's own topic, and a newcomer
        with pytest.raises(Refused) as err:
            f.add_frame(source, 2147483647 * SEC, make_detections([(0, 0, 1, 0.99, 0.99)], None, RNG),
                        clock_ns=NOW + 10 * SEC)
        assert err.value.reason == "future_stamp" and "ahead of the fusion's clock" in str(err.value)
    assert f.time_ns == time_ns and f.counters["refused.future_stamp"] == 2
    after = f.fused()
    assert np.array_equal(np.sort(after["track_id"]), np.sort(before["track_id"]))
    assert f.sources["/uav2"].refused == {"future_stamp": 1}


def test_stamps_are_checked_against_the_uavs_own_and_the_swarms_without_a_clock():
    """Offline without log times: a jump beyond stamp_tolerance is refused; a later frame that
    follows on is fused."""
    f, _ = fused_ch5()
    last = max(s for s, _, _ in thesis_ch5_frames(stamp0_ns=NOW))
    empty = np.zeros(0, DETECTION_DTYPE)
    with pytest.raises(Refused, match="after its UAV's newest frame"):
        f.add_frame("/uav1", last + 3600 * SEC, empty)
    with pytest.raises(Refused, match="after the swarm's newest frame"):
        f.add_frame("/uav3", last + 3600 * SEC, empty)
    assert f.add_frame("/uav3", last + 5 * SEC, empty) == "queued"
    # with a clock, the time passed since the UAV's newest frame is allowed for too
    assert f.add_frame("/uav4", last + 5 * SEC, empty, clock_ns=last + 5 * SEC) == "queued"
    assert f.add_frame("/uav4", last + 65 * SEC, empty, clock_ns=last + 60 * SEC) == "queued"
    with pytest.raises(Refused, match="ahead of the fusion's clock"):
        f.add_frame("/uav4", last + 200 * SEC, empty, clock_ns=last + 61 * SEC)


def test_rate_limit_per_uav_on_the_fusion_clock():
    f = make_fuser("evidence", hand_params(max_frame_rate=10.0), CLASSES)
    empty = np.zeros(0, DETECTION_DTYPE)
    taken = refused = 0
    for k in range(100):                      # 100 frames in 2 s: 50 Hz
        t = NOW + k * 20_000_000
        try:
            f.add_frame("/uav1", t, empty, clock_ns=t)
            taken += 1
        except Refused as e:
            assert e.reason == "rate_limited"
            refused += 1
    assert taken == pytest.approx(10 + 2 * 10, abs=2) and taken + refused == 100
    assert f.add_frame("/uav2", NOW + 2 * SEC, empty, clock_ns=NOW + 2 * SEC) == "queued"   # its own bucket


def test_point_cap_and_unknown_class_refuse_the_whole_frame():
    f = make_fuser("evidence", hand_params(max_points_per_message=5), CLASSES)
    many = make_detections([(x, 0.0, 1, 0.9, 0.9) for x in range(6)], None, RNG)
    with pytest.raises(Refused, match="6 candidates in one frame") as err:
        f.add_frame("/uav1", NOW, many)
    assert err.value.reason == "too_many_points"
    bad = make_detections([(0.0, 0.0, 1, 0.9, 0.9), (5.0, 0.0, 999, 0.9, 0.9)], None, RNG)
    with pytest.raises(Refused, match="class_id 999 is not in the targets list") as err:
        f.add_frame("/uav1", NOW, bad)
    assert err.value.reason == "unknown_class"
    assert f.fused(NOW).size == 0 and f.counters["refused"] == 2 and f.counters["frames"] == 0


@pytest.mark.parametrize("method", ["evidence", "geometric", "relative"])
def test_one_uavs_flood_prunes_only_its_own_targets(method):
    params = hand_params(max_tracks=60, max_tracks_per_uav=40, max_points_per_message=500)
    f, before = fused_ch5(params, method)
    own = set(before["track_id"].tolist())
    stamp = NOW + 10 * SEC
    for k in range(3):                        # 3 x 100 confident candidates far from the UAV's targets
        items = [(500.0 + 3.0 * i, 100.0 * k, 1, 0.99, 0.99) for i in range(100)]
        d = make_detections(items, None, RNG)
        d["u"], d["v"] = np.arange(100) * 7.0, 50.0 * k
        f.add_frame("/uav8", stamp + k * SEC, d, clock_ns=stamp + k * SEC)
    f.flush()
    after = f.fused()
    assert own <= set(after["track_id"].tolist()), "the flood evicted another UAV's targets"
    assert len(after) - len(own) <= 40
    assert f.counters["pruned_budget"] >= 260


def test_namespace_patterns_use_rcls_wildcards():
    assert namespace_allowed("/uav1", ["/uav*"]) and not namespace_allowed("/evil", ["/uav*"])
    assert not namespace_allowed("/uav1/evil", ["/uav*"])         # * is one name token
    assert namespace_allowed("/swarm/uav1", ["/swarm/**"]) and namespace_allowed("", ["/**"])
