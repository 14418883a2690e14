"""Parameters, multiply-adds, CPU latency and memory vs kornia's LoFTR. See
``affineformer.benchmarking.cost`` for what is measured and how."""

import sys

from affineformer.benchmarking.cost import main

if __name__ == "__main__":
    sys.exit(main())
