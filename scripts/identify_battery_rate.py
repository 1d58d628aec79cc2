"""Identify the plant's marginal fuel cost of battery energy (E_eq's rate), per plant variant and
ambient, and write it (``ecoheat_core.identify.battery_rate``). The package's file is
``ecoheat_core/params/battery_rate.json``; it is written only when named:

    python scripts/identify_battery_rate.py --out ecoheat_core/params/battery_rate.json \
        --doc docs/yardstick.md

``--doc`` rewrites the rate table's rows of that page from the file written (or, without
``--out``'s identification, with ``--from FILE``, from an existing file).
"""

import argparse
import json
import sys

from ecoheat_core.identify.battery_rate import identify


def doc_rows(data: dict, text: str) -> str:
    """The page ``text`` with each variant's table row made from ``data`` (eta_batt at each
    identified ambient, soc_cs at +20 / -8 C, the worst R^2)."""
    lines = text.splitlines()
    for name, v in data["variants"].items():
        label = "default" if name == "default" else f"`{name}`"
        pts = sorted(v["points"], key=lambda p: p["ambient_c"])
        soc = {p["ambient_c"]: p["soc_cs"] for p in pts}
        for i, line in enumerate(lines):
            if line.startswith(f"| {label} "):
                cells = [c.strip() for c in line.strip("|").split("|")]
                cells[1:1 + len(pts)] = [f"{p['eta_batt']:.3f}" for p in pts]
                cells[-2] = f"{soc[20.0]:.3f} / {soc[-8.0]:.3f}"
                cells[-1] = f"{min(p['r2'] for p in pts):.4f}"
                lines[i] = "| " + " | ".join(cells) + " |"
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--out", help="identify, and write the rate file (JSON) here")
    g.add_argument("--from", dest="src", help="an existing rate file (with --doc)")
    ap.add_argument("--doc", help="a page whose rate table rows to rewrite")
    args = ap.parse_args()
    if args.out:
        data = identify(progress=lambda m: print(m, file=sys.stderr))
        with open(args.out, "w") as fh:
            json.dump(data, fh, indent=1)
            fh.write("\n")
        print(f"wrote {args.out}", file=sys.stderr)
    else:
        with open(args.src) as fh:
            data = json.load(fh)
    if args.doc:
        with open(args.doc) as fh:
            text = fh.read()
        with open(args.doc, "w") as fh:
            fh.write(doc_rows(data, text))
        print(f"rewrote the rate table of {args.doc}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
