"""Start-up of the command line: ``sportspose --help`` (target < 0.25 s), against a bare interpreter.

Each round runs, in fresh processes, a bare ``python -c pass``, ``import numpy``
and ``sportspose --help`` (the console script's ``main``), interleaved, so that
the load hits all three alike; the medians are printed with the load average
before and after, and what the parser's modules import on top of numpy.

The children run with Python's bytecode cache on, after one warm-up run, as an
installed package runs (``pip install`` compiles the ``.pyc`` files): with
``PYTHONDONTWRITEBYTECODE`` set and no cache written before, as in some sandboxes,
every start compiles every source again, numpy's included (0.6 s here).
``--no-bytecode-cache`` measures that case (an empty cache folder, nothing written).

    .venv/bin/python benchmarks/bench_startup.py [--runs 15] [--no-bytecode-cache]
"""
import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

from loadavg import load_average

CASES = (("python -c pass", "pass"),
         ("import numpy", "import numpy"),
         ("sportspose --help", "import sys; from sportspose.qa.cli import main; sys.argv = ['sportspose', '--help']\n"
                               "try:\n    main()\nexcept SystemExit:\n    pass"))



def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--no-bytecode-cache", action="store_true",
                    help="children compile the sources at every start (PYTHONDONTWRITEBYTECODE=1)")
    args = ap.parse_args(argv)
    env = dict(os.environ)
    if args.no_bytecode_cache:      # read from an empty cache folder, write nothing: compile every start
        env.update(PYTHONDONTWRITEBYTECODE="1", PYTHONPYCACHEPREFIX=tempfile.mkdtemp(prefix="no_pyc_"))
    else:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs); bytecode cache "
          f"{'off' if args.no_bytecode_cache else 'on (one warm-up run first)'}")

    def run(code):
        subprocess.run([sys.executable, "-c", code], check=True, stdout=subprocess.DEVNULL, env=env)

    for _, code in CASES:
        run(code)                                   # warm-up: writes the bytecode cache where it is on
    times = {name: [] for name, _ in CASES}
    for _ in range(args.runs):
        for name, code in CASES:
            t0 = time.perf_counter()
            run(code)
            times[name].append(time.perf_counter() - t0)
    for name, _ in CASES:
        print(f"{name:20s} median {statistics.median(times[name]):.3f} s  (min {min(times[name]):.3f} s, "
              f"{args.runs} runs)")
    help_s = statistics.median(times["sportspose --help"])
    print(f"sportspose --help: {help_s:.3f} s (target < 0.25 s), "
          f"{help_s - statistics.median(times['import numpy']):.3f} s beyond importing numpy")
    print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
