"""A hostile process on the DDS domain, for the fusion's trust tests (run as a script, one
process per attack; no tests here):

    python hostile_peer.py ATTACK [ATTACK ...]

Each attack publishes detections the way a misbehaving or malicious peer would:

- ``future``: one frame on /uav9/atr/detections stamped 2147483647 s (2038), once subscribed
- ``evil``: a fake target on /evil/atr/detections (a namespace the fusion is not told to trust)
- ``flood``: one frame of 600 candidates on /uav8/atr/detections, then three of 400 (at FLOOD_XY)
- ``class``: a frame with class_id 999 on /uav7/atr/detections
- ``rate``: 400 frames on /uav6/atr/detections 2 ms apart (stamps 5 ms apart): a few hundred a
  second even on a loaded machine (paced at 5 ms, a loaded sender fell under the fusion's limit;
  unpaced, the writer's history overwrote most of them before delivery)
- ``second=NS``: fake targets on NS/atr/detections, where the real UAV already publishes (from
  `SECOND_DELAY_S` after matching: a message that comes before the fusion's graph shows the
  second publisher cannot be told from the UAV's own, see docs/fusion.md)

It prints one line per attack ("ATTACK sent N") and exits after `HOLD_S` seconds, so DDS
discovery has seen it. The fake targets stand at FAKE_XY.
"""
from __future__ import annotations

import sys
import time

import numpy as np

FAKE_XY = (-30.0, 25.0)
FLOOD_XY = (200.0, 200.0)
HOLD_S = 1.5
SECOND_DELAY_S = 1.0
MATCH_TIMEOUT_S = 15.0


def fake(n: int, class_id: int = 1, xy=FAKE_XY) -> np.ndarray:
    """n confident candidates of `class_id`, 3 m apart in x from `xy`."""
    from atr_ros.core.records import DETECTION_DTYPE
    d = np.zeros(n, DETECTION_DTYPE)
    d["x"] = xy[0] + np.arange(n) * 3.0
    d["y"] = xy[1]
    d["u"] = d["v"] = 10.0
    d["score"] = d["z1"] = d["z2"] = 0.99
    d["class_id"] = class_id
    d["declared"] = 1
    return d


def main(argv: list[str]) -> int:
    import rclpy
    from sensor_msgs.msg import PointCloud2

    from atr_ros.interfaces.convert import make_header, records_to_pointcloud2
    from atr_ros.interfaces.qos import reliable_qos

    rclpy.init()
    node = rclpy.create_node("hostile_peer")
    pubs = {}

    def pub(ns):
        if ns not in pubs:
            pubs[ns] = node.create_publisher(PointCloud2, f"{ns}/atr/detections", reliable_qos(depth=50))
        return pubs[ns]

    def matched(p) -> bool:
        end = time.monotonic() + MATCH_TIMEOUT_S
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
            if p.get_subscription_count() > 0:
                return True
        return False

    def send(p, stamp_ns, dets):
        p.publish(records_to_pointcloud2(dets, make_header(int(stamp_ns), "map")))

    plan = {"future": "/uav9", "evil": "/evil", "flood": "/uav8", "class": "/uav7", "rate": "/uav6"}
    for attack in argv:
        if attack.startswith("second="):
            pub(attack.split("=", 1)[1])
        else:
            pub(plan[attack])
    for attack in argv:
        now = time.time_ns()
        if attack == "future":
            p = pub("/uav9")
            matched(p)
            send(p, 2147483647 * 10**9, fake(1))
            n = 1
        elif attack == "evil":
            p, n = pub("/evil"), 0
            end = time.monotonic() + HOLD_S
            while time.monotonic() < end:       # nobody should ever subscribe: just keep offering it
                send(p, time.time_ns(), fake(1))
                n += 1
                rclpy.spin_once(node, timeout_sec=0.1)
        elif attack == "flood":
            p = pub("/uav8")
            matched(p)
            send(p, now, fake(600, xy=FLOOD_XY))
            for k in range(3):
                time.sleep(0.1)
                send(p, now + (k + 1) * 100_000_000, fake(400, xy=(FLOOD_XY[0], FLOOD_XY[1] + 10.0 * k)))
            n = 4
        elif attack == "class":
            p = pub("/uav7")
            matched(p)
            send(p, now, fake(1, class_id=999))
            n = 1
        elif attack == "rate":
            p = pub("/uav6")
            matched(p)
            empty = fake(0)
            for n in range(400):
                send(p, now + n * 5_000_000, empty)
                time.sleep(0.002)
            n = 400
        else:
            p = pub(attack.split("=", 1)[1])
            matched(p)
            time.sleep(SECOND_DELAY_S)
            end, n = time.monotonic() + HOLD_S, 0
            while time.monotonic() < end:
                send(p, time.time_ns(), fake(1))
                n += 1
                rclpy.spin_once(node, timeout_sec=0.1)
        print(f"{attack} sent {n}", flush=True)
    end = time.monotonic() + HOLD_S
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
