"""How well do a real scene's images determine its ground truth? Reconstruct it again with the focal
length held at a few multiples of the built model's, and report for each the reprojection error and
how far every pair's relative pose moves (:func:`~affineformer.data.real.pseudo_gt.pose_spread`).

Where the error barely rises while the poses move by degrees, the focal length (and with it the
relative poses) is not identifiable from the images, and the pairs' ground truth is that uncertain.

    python scripts/probe_real_focal.py --scenes kapture-cour-carree kapture-maupertuis \
        --scales 0.9 0.95 1.05 1.1
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np

from affineformer.data.real.build import DEFAULT_CACHE, EVAL_THREADS, download, read_images
from affineformer.data.real.pseudo_gt import SceneModel, pose_spread, sift_reconstruction, sparse_poses
from affineformer.data.real.sources import SCENES
from affineformer.sfm.database import import_pycolmap


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", required=True, help="built scenes (photos or video)")
    ap.add_argument("--scales", nargs="+", type=float, default=[0.9, 0.95, 1.05, 1.1])
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    args = ap.parse_args(argv)
    pycolmap = import_pycolmap()
    by_name = {s.name: s for s in SCENES}
    for name in args.scenes:
        scene = by_name[name]
        model = SceneModel.load(args.cache / name / "model.npz")
        f0 = float(model.K[0, 0, 0])
        print(f"{name}: ground truth f = {f0:.1f} px, {model.stats['points']} points, "
              f"{model.stats['mean_reprojection_error_px']:.3f} px")
        with tempfile.TemporaryDirectory() as tmp:
            raw = Path(tmp) / "raw"
            names = read_images(scene, download(scene, args.cache / "downloads"), raw)
            for scale in args.scales:
                work = Path(tmp) / f"s{scale}"
                try:
                    sparse = sift_reconstruction(
                        raw, work, names, single_camera=scene.single_camera, matching=scene.matching,
                        num_threads=EVAL_THREADS, focal=scale * f0,
                    )
                except Exception as e:  # noqa: BLE001 - a probe: report and go on
                    print(f"  f x {scale:<5g} no model ({e})")
                    continue
                rec = pycolmap.Reconstruction(str(sparse))
                spread = np.array(list(pose_spread(model, [sparse_poses(sparse)]).values()))
                finite = spread[np.isfinite(spread)]
                print(
                    f"  f x {scale:<5g} {rec.num_reg_images()}/{len(names)} registered, "
                    f"{rec.num_points3D()} points, {rec.compute_mean_reprojection_error():.3f} px; "
                    f"pose moves median {np.median(finite):.2f} deg, max {finite.max():.2f} deg "
                    f"over {len(finite)} pairs"
                )
                shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
