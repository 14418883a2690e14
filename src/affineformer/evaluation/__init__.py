"""Evaluation: the LoFTR-family protocols (:mod:`.metrics`; the RANSAC fits are
:mod:`affineformer.ransac`'s), the benchmarks (:mod:`.benchmarks`: the pair types and the registry;
:mod:`.readers`: MegaDepth-1500, ScanNet-1500 and HPatches in their upstream layouts;
:mod:`.synthetic`: the procedural benchmarks) and the runner that puts every method through the same
pairs and estimator (:mod:`.runner`).

Submodules are imported on use; ``from affineformer.evaluation import metrics`` is light.
"""
