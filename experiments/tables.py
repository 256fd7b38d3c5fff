"""Reproduce the thesis's Tables 4.1-4.3 (thin wrapper over ``jshape.tables``; same as ``jshape tables``).

Usage: python experiments/tables.py [--figures] [--out docs/results]
"""
import argparse

from jshape import tables

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="docs/results")
    p.add_argument("--figures", action="store_true")
    a = p.parse_args()
    print(tables.run(out_dir=a.out, figures=a.figures))
