"""Where an outage starts matters: the lower the aircraft, the tighter the vertical alert limit.

One 20 s GBAS outage on the default approach (three IMUs), starting at four heights above the
runway threshold; RUNS Monte-Carlo runs each. Prints, per height, the largest vertical
protection level while coasting against the smallest vertical alert limit of that stretch (the
CAT I VAL shrinks towards the threshold), and the verdict.

    python examples/sweep_outage_height.py [RUNS]
"""

import sys

import cosim

RUNS = int(sys.argv[1]) if len(sys.argv) > 1 else 5

print(f"{'outage at':>10} {'VPL max':>8} {'VAL min':>8}  verdict")
for height_m in (800.0, 400.0, 200.0, 100.0):
    outage = {"at_height_m": height_m, "duration_s": 20.0}
    sc = cosim.load_scenario("edve-rwy26", **{"gbas.outages": [outage]})
    result = cosim.run(sc, runs=RUNS, progress=False)
    coasting = result.nav[~result.nav["gbas_available"]]
    print(
        f"{height_m:>8.0f} m {coasting['vpl_m'].max():>7.2f}m {coasting['val_m'].min():>7.2f}m"
        f"  {result.verdict}"
    )
