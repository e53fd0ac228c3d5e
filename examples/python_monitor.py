#!/usr/bin/env python3
"""A monitoring client, written from docs/PROTOCOL.md only: it connects to the monitor endpoint
of a running CDPR (one endpoint, client mode, the processes' transport), subscribes to every key
under the prefix and checks that it sees every message: per key, the count and the gaps and
repeats in the messages' sequence numbers (pip install eclipse-zenoh).

Usage: python3 examples/python_monitor.py --connect tcp/127.0.0.1:PORT --prefix PREFIX
(`cdpr run --distributed` prints both). It ends when the state has stopped for --quiet-s after
the first one (the run ended), or after --timeout-s, and prints a JSON report.
"""

import argparse
import json
import sys
import time

import zenoh

# The sequence number each kind of message carries (docs/PROTOCOL.md): consecutive messages on
# one key carry consecutive numbers.
SEQ_FIELD = {"state": "seq", "cmd": "seq", "applied": "cmd_seq", "status": "seq", "coordinator": "state_seq"}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--prefix", required=True)
    ap.add_argument("--timeout-s", type=float, default=120.0)
    ap.add_argument("--quiet-s", type=float, default=3.0)
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    # The router's transport (docs/PROTOCOL.md, "Monitoring and the lab topology").
    conf.insert_json5("transport/unicast/lowlatency", "true")
    conf.insert_json5("transport/unicast/qos/enabled", "false")
    seqs = {}
    rejected = {}
    undecoded = 0
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(f"{args.prefix}/**")
        start = time.monotonic()
        last_state = None
        while time.monotonic() - start < args.timeout_s:
            if last_state is not None and time.monotonic() - last_state > args.quiet_s:
                break
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.002)
                continue
            key = str(sample.key_expr)[len(args.prefix) + 1 :]
            try:
                msg = json.loads(sample.payload.to_bytes())
                seq = msg[SEQ_FIELD[key.split("/")[-1]]]
            except (ValueError, KeyError, TypeError):
                undecoded += 1
                continue
            # An applied velocity names the command it applies; 0 while none (holding).
            if not (key.endswith("/applied") and seq == 0):
                seqs.setdefault(key, []).append(seq)
            if key.endswith("/status"):
                rejected[key] = msg["rejected"]
            if key == "state":
                last_state = time.monotonic()
    keys = {}
    for key, s in sorted(seqs.items()):
        distinct = set(s)
        keys[key] = {
            "count": len(s),
            "first": min(s),
            "last": max(s),
            "missing": max(s) - min(s) + 1 - len(distinct),
            "repeated": len(s) - len(distinct),
            "first_missing": sorted(set(range(min(s), max(s) + 1)) - distinct)[:10],
        }
    # What each agent had refused by its last status (a repeated command would count there).
    print(json.dumps({"keys": keys, "rejected": rejected, "undecoded": undecoded}))
    return 0 if keys else 1


if __name__ == "__main__":
    sys.exit(main())
