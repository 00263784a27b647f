"""Run every benchmark in bench/ and print their tables (``--smoke``: a quick pass for CI)."""

from __future__ import annotations

import argparse
import importlib
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="short runs, for CI")
    ap.add_argument("only", nargs="*", help="benchmark module names (default: all)")
    args = ap.parse_args()
    sys.path.insert(0, str(HERE.parent))
    names = args.only or sorted(p.stem for p in HERE.glob("bench_*.py"))
    for name in names:
        print(f"\n##### {name}")
        module = importlib.import_module(f"bench.{name}")
        module.main(smoke=args.smoke)
    return 0


if __name__ == "__main__":
    sys.exit(main())
