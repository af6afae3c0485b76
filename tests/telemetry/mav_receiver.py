"""A separate ground-side process for the telemetry tests: pymavlink ``udpin`` receiver.

Usage: ``python mav_receiver.py URL OUT_JSON [--key HEX] [--idle-s S] [--max-s S]``.
Prints ``READY`` once listening, receives until no packet came for ``--idle-s`` after the first
one (or ``--max-s`` in all), then writes to OUT_JSON: every accepted message (type, seq, source,
signed, fields), the count of rejected/bad packets and pymavlink's signing counters.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"  # pymavlink reads this at import

from pymavlink import mavutil  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--key", default=None, help="signing key, 64 hex digits")
    ap.add_argument("--idle-s", type=float, default=1.5)
    ap.add_argument("--max-s", type=float, default=30.0)
    args = ap.parse_args()
    conn = mavutil.mavlink_connection(args.url, dialect="common", source_system=255)
    conn.mav.robust_parsing = True  # rejected packets become BAD_DATA instead of exceptions
    if args.key is not None:
        conn.setup_signing(bytes.fromhex(args.key), sign_outgoing=False)
    print("READY", flush=True)
    msgs, bad = [], []
    start, last = time.monotonic(), None
    while time.monotonic() - start < args.max_s:
        if last is not None and time.monotonic() - last > args.idle_s:
            break
        m = conn.recv_match(blocking=True, timeout=0.2)
        if m is None:
            continue
        last = time.monotonic()
        if m.get_type() == "BAD_DATA":
            bad.append(str(m.reason))
            continue
        d = m.to_dict()
        d = {k: (v.decode(errors="replace") if isinstance(v, bytes) else v) for k, v in d.items()}
        msgs.append(
            {
                "type": m.get_type(),
                "seq": m.get_seq(),
                "sys": m.get_srcSystem(),
                "comp": m.get_srcComponent(),
                "signed": bool(m._signed),
                "fields": d,
            }
        )
    s = conn.mav.signing
    out = {
        "msgs": msgs,
        "bad": bad,
        "goodsig": s.goodsig_count,
        "badsig": s.badsig_count,
        "reject": s.reject_count,
    }
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump(out, f)
    conn.close()


if __name__ == "__main__":
    sys.exit(main())
