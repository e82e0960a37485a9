"""`make bench`: run every bench/bench_*.py module's ``main()`` in turn; each prints its table."""

import importlib
import pkgutil
import sys
from pathlib import Path

import bench  # noqa: F401  (sets sys.path through bench.common)
from bench import common  # noqa: F401


def main(argv):
    wanted = set(argv)
    names = sorted(m.name for m in pkgutil.iter_modules([str(Path(__file__).parent)])
                   if m.name.startswith("bench_"))
    for name in names:
        if wanted and name not in wanted and name.removeprefix("bench_") not in wanted:
            continue
        importlib.import_module(f"bench.{name}").main()


if __name__ == "__main__":
    main(sys.argv[1:])
