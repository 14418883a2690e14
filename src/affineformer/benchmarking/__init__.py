"""Cost benchmarks (:mod:`affineformer.benchmarking.cost`).

This package module imports nothing heavy, so the CLI can read :data:`COST_IMAGES` for its ``--help``
without importing torch.
"""

#: Input pairs of :func:`affineformer.benchmarking.cost.make_batch`: noise, or the bundled sample pair.
COST_IMAGES = ("noise", "sample")
