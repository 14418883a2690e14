"""Evaluation: the LoFTR-family protocols (:mod:`.metrics`), benchmarks (:mod:`.benchmarks`) and the
runner that puts every method through the same pairs and estimator (:mod:`.runner`).

Submodules are imported on use; ``from affineformer.evaluation import metrics`` is light.
"""
