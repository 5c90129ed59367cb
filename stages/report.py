"""DVC stage `report`: benchmark tables and figures from the MCAP run logs.

Usage:
    python stages/report.py [hydra-style overrides]
        -> results/tables/benchmark_<setting>.{md,tex,csv},
           results/figures/benchmark_<setting>_{time,length}.{png,pdf}
        from every results/<system>/runs/<setting>/<label>.mcap

No params beyond the paths; overrides are accepted (and validated) like every stage.
"""

import logging
import sys

from nscdf.config import load_params
from nscdf.report.benchmark import run_report


def main(argv: list[str]) -> None:
    load_params(argv)  # validates overrides; the report itself needs no params
    run_report("results", "results/tables", "results/figures")


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    main(sys.argv[1:])
