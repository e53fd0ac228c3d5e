#!/usr/bin/env python3
"""A client in another language, written from docs/PROTOCOL.md only: it reads the CDPR's state
and adds an obstacle, with Zenoh's Python API (pip install eclipse-zenoh).

Usage: python3 examples/python_client.py --connect tcp/127.0.0.1:PORT --prefix PREFIX
(`cdpr run --distributed` prints both). It reads one state snapshot, places a cylinder 1 m ahead
of the platform (obstacle id 7), waits until the state lists it, and prints a JSON report.
"""

import argparse
import json
import sys
import time

import zenoh


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--prefix", required=True)
    ap.add_argument("--timeout-s", type=float, default=10.0)
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    # The processes' transport (docs/PROTOCOL.md, "Zenoh sessions").
    conf.insert_json5("transport/unicast/lowlatency", "true")
    conf.insert_json5("transport/unicast/qos/enabled", "false")
    report = {"states": 0, "obstacle_seen": False}
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(f"{args.prefix}/state")
        deadline = time.monotonic() + args.timeout_s
        placed = False
        while time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.005)
                continue
            state = json.loads(sample.payload.to_bytes())
            if state.get("schema") != 1:
                print(f"unknown schema {state.get('schema')}", file=sys.stderr)
                return 1
            report["states"] += 1
            mp = state["mp"]
            if not placed:
                report["first_state"] = {"seq": state["seq"], "mp": mp}
                obstacle = {"id": 7, "p": [mp[0] + 1.0, mp[1], 0.0], "diameter_m": 0.3, "height_m": 0.5}
                session.put(
                    f"{args.prefix}/obstacle/7",
                    json.dumps(obstacle),
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                )
                report["placed"] = obstacle
                placed = True
            elif any(o["id"] == 7 for o in state["obstacles"]):
                report["obstacle_seen"] = True
                report["seen_in_state"] = state["seq"]
                break
    print(json.dumps(report))
    return 0 if report["obstacle_seen"] else 1


if __name__ == "__main__":
    sys.exit(main())
