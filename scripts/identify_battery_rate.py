"""Identify the plant's marginal fuel cost of battery energy (E_eq's rate), per plant variant and
ambient, and write it (``ecoheat_core.identify.battery_rate``). The package's file is
``ecoheat_core/params/battery_rate.json``; it is written only when named:

    python scripts/identify_battery_rate.py --out ecoheat_core/params/battery_rate.json
"""

import argparse
import json
import sys

from ecoheat_core.identify.battery_rate import identify


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="the rate file to write (JSON)")
    args = ap.parse_args()
    data = identify(progress=lambda m: print(m, file=sys.stderr))
    with open(args.out, "w") as fh:
        json.dump(data, fh, indent=1)
        fh.write("\n")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
