"""Run benchmarks: ``python -m nlvrl.bench NAME [NAME ...]`` or ``all``."""
import argparse
import json
import sys

import nlvrl  # noqa: F401  (variant and LLVM set-up)
from nlvrl.bench import load_all
from nlvrl.errors import log_to_stderr, report


def main(argv=None):
    benchmarks = load_all()
    parser = argparse.ArgumentParser(
        prog="python -m nlvrl.bench",
        description="Print one JSON line per figure: name, value, unit, the baseline measured in the "
                    "same run (or a published figure, named), and value/baseline.")
    parser.add_argument("names", nargs="+", metavar="NAME",
                        help=f"benchmarks to run, or 'all'; known: {', '.join(sorted(benchmarks))}")
    parser.add_argument("--debug", action="store_true",
                        help="on an error, print the whole traceback (by default its root cause in one "
                             "line; exit status 2 for bad input, 1 for other failures)")
    args = parser.parse_args(argv)
    log_to_stderr()   # stdout carries only this command's output
    names = sorted(benchmarks) if args.names == ["all"] else args.names
    unknown = [n for n in names if n not in benchmarks]
    if unknown:
        parser.error(f"unknown benchmark(s) {', '.join(unknown)}; known: {', '.join(sorted(benchmarks))}")
    try:
        for name in names:
            for figure in benchmarks[name]():
                print(json.dumps(figure.as_dict(), allow_nan=False), flush=True)
    except (RuntimeError, ValueError, OSError, MemoryError) as error:
        return report(parser.prog, error, args.debug)
    return 0


if __name__ == "__main__":
    sys.exit(main())
