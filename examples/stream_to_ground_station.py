"""Stream a run to a ground station over MAVLink 2, as QGroundControl or MAVProxy would see it.

Flies the default approach and sends its telemetry live to a UDP address (default
``udpout:127.0.0.1:14550``, where QGroundControl and MAVProxy listen), as fast as it runs, or
paced at ``--speed X`` times real time. The same packets go to ``telemetry.tlog`` in the run
directory, so ``cosim replay`` can send them again later.

    python examples/stream_to_ground_station.py [URL] [--speed X] [--out DIR]
"""

import argparse
import tempfile

from pymavlink import mavutil

import cosim

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("url", nargs="?", default="udpout:127.0.0.1:14550")
parser.add_argument(
    "--speed", type=float, default=None, help="times real time (default: no pacing)"
)
parser.add_argument("--out", default=None, help="run directory (default: a temporary one)")
args = parser.parse_args()

out = args.out or tempfile.mkdtemp(prefix="cosim-stream-")
result = cosim.run("edve-rwy26", out=out, mavlink=args.url, speed=args.speed, progress=False)

log = mavutil.mavlink_connection(str(result.out / "telemetry.tlog"), dialect="common")
counts: dict[str, int] = {}
while (msg := log.recv_match()) is not None:
    counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
print(
    f"streamed {sum(counts.values())} MAVLink packets of {result.scenario.scenario.name} to {args.url}"
)
print("  " + ", ".join(f"{n} {name}" for name, n in sorted(counts.items())))
print(f"  {result.verdict}")
print(f"  log: {result.out / 'telemetry.tlog'} (cosim replay it to a ground tool)")
