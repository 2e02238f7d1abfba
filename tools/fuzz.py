"""Long seeded fuzz run of the input edges (docs/reliability.md): the generators and rigs of
tests/fuzz/fuzzlib.py, N cases per kind, the invariant checked after every case.

    .venv/bin/python tools/fuzz.py --cases 1000000 [--kinds nmea,mavlink,can,config] [--seed 1] [--json]

Prints, per kind: cases, invariant failures (the first few with their case seed), what the
edge rejected (its counters), and the time taken. Exit status 1 if any invariant failed.
"""
from __future__ import annotations

import argparse
import json
import logging
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "fuzz"))
import fuzzlib as F  # noqa: E402

KINDS = ("nmea", "mavlink", "can", "config")


def run_kind(kind: str, cases: int, seed: int) -> dict:
    rigs = {"nmea": F.NmeaRig, "mavlink": F.MavlinkRig, "can": F.CanRig, "config": F.ConfigRig}
    rig = rigs[kind]()
    failures: list[dict] = []
    t0 = time.perf_counter()
    for i in range(cases):
        case_seed = seed * 1_000_003 + i
        rng = random.Random(case_seed)
        try:
            if kind == "nmea":
                rig.case(F.make_nmea(rng, rig.corpus))
            elif kind == "mavlink":
                rig.case(F.make_mavlink(rng, rig.tx), rng)
            elif kind == "can":
                rig.case(F.make_can(rng), rng)
            else:
                rig.case(F.make_config(rng, rig.corpus))
        except Exception as err:   # noqa: BLE001  (an invariant failed or the edge raised: report it)
            failures.append({"case_seed": case_seed, "error": f"{type(err).__name__}: {str(err)[:300]}"})
            rigs_kind = rigs[kind]
            if kind == "can":
                rig.close()
            rig = rigs_kind()                      # a fresh rig after a failure
    out = {"kind": kind, "cases": cases, "failures": len(failures), "first_failures": failures[:5],
           "seconds": round(time.perf_counter() - t0, 1)}
    if kind == "nmea":
        st = rig.src.stats
        out["counters_last_rig"] = {"received": st.received, "accepted": st.accepted, "invalid": st.invalid,
                                    "ignored": st.ignored, "rejected": st.rejected, "rejected_by": st.rejected_by}
    elif kind == "mavlink":
        ls = rig.bench.vehicle.links[0].stats
        out["counters_last_rig"] = {"rx": ls.rx, "bad_data": ls.bad_data, "handler_errors": ls.handler_errors,
                                    "nav_rejected_by": rig.nav.stats.rejected_by}
    elif kind == "can":
        st = rig.adapter.stats
        out["counters_last_rig"] = {"rx": vars(st.rx), "rx_status_implausible": st.rx_status_implausible,
                                    "handler_errors": st.handler_errors}
        rig.close()
    else:
        out["counters_last_rig"] = {"refused": rig.refused, "accepted": rig.cases - rig.refused}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=10_000, help="cases per kind")
    p.add_argument("--kinds", default=",".join(KINDS))
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    logging.disable(logging.CRITICAL)          # the edges log bad input; here it is all bad input
    results = [run_kind(k, args.cases, args.seed) for k in args.kinds.split(",")]
    if args.json:
        print(json.dumps(results, indent=1))
    else:
        for r in results:
            print(f"{r['kind']:8s} cases {r['cases']:>9,d}  invariant failures {r['failures']}  "
                  f"{r['seconds']:8.1f} s  {json.dumps(r['counters_last_rig'])}")
            for f in r["first_failures"]:
                print(f"         case seed {f['case_seed']}: {f['error']}")
    return 1 if any(r["failures"] for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
