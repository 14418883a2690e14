"""ONNX export of the network and an ONNX Runtime network that stands in for it in :class:`Matcher`.

The exported graph is the paper's single pass for one image pair (:meth:`AffineFormer.forward`),
fp32, with dynamic image sizes (``torch.export`` with symbolic sizes, then ``torch.onnx``; opset
:data:`DEFAULT_OPSET`):

=========== ======================= =============================================================
input       shape / type            meaning
=========== ======================= =============================================================
image0      (1, 1, H0, W0) float32  grey image in [0, 1]; H0, W0 multiples of 32 (pad bottom-right)
mask0       (1, H0, W0) bool        True on the image's own pixels, False on the padding
image1      (1, 1, H1, W1) float32  the other image; its size may differ from image 0's
mask1       (1, H1, W1) bool
threshold   () float32              coarse match score threshold (the weights' default is in the
                                    metadata)
=========== ======================= =============================================================

Outputs ``keypoints0``, ``keypoints1`` ``(K, 2)`` float32 pixels (x, y) of the padded inputs
(docs/conventions.md) and ``confidence`` ``(K,)``; ``keypoints1`` is clamped to the padded image
(:class:`OnnxNetwork` clamps to the unpadded one, as the torch network does). The file's metadata
(key :data:`METADATA_KEY`, JSON) carries the model config, the weights' validated inference
defaults (threshold, refinement passes, prewarp, confidence calibration, non-overlap check) and the
source weights file, so that ``Matcher(backend="onnxruntime")`` behaves as the torch path does.
What runs around the network (resizing, prewarp, rotation search, calibration, RANSAC) stays in
Python, shared with the torch path.

Sizes: an image side lies in 32..:data:`MAX_SIDE` pixels. The exported graph computes the dense
``N x M`` assignment (eager inference computes it in chunks, in place): about ``4 N M`` bytes, 0.6 GB
for two 1024 x 768 images.
"""

from __future__ import annotations

import json
import logging
import os
import warnings
from pathlib import Path

import numpy as np

from ..errors import UserError

logger = logging.getLogger(__name__)

#: Graph inputs and outputs, in order.
INPUT_NAMES = ("image0", "mask0", "image1", "mask1", "threshold")
OUTPUT_NAMES = ("keypoints0", "keypoints1", "confidence")
#: The ONNX opset of :func:`export_onnx` (ONNX Runtime >= 1.14 runs it).
DEFAULT_OPSET = 18
#: Longest image side an exported graph accepts (a multiple of 32).
MAX_SIDE = 4096
#: Metadata key of the JSON record :func:`export_onnx` writes.
METADATA_KEY = "affineformer"
#: ``Matcher(backend=...)``.
BACKENDS = ("torch", "onnxruntime")


def require_onnx(what: str) -> None:
    """A one-line :class:`UserError` when the optional ``onnx`` extra is missing."""
    import importlib.util

    need = ("onnx", "onnxscript") if what == "export" else ("onnxruntime",)
    missing = [m for m in need if importlib.util.find_spec(m) is None]
    if missing:
        raise UserError(
            f"ONNX {what} needs {' and '.join(missing)}: pip install 'affineformer[onnx]'"
        )


def _graph_module(model):
    """``model`` as a module with the graph's positional inputs and outputs."""
    import torch

    from ..geometry import clamp_to_image

    class PairGraph(torch.nn.Module):
        def __init__(self, net) -> None:
            super().__init__()
            self.net = net

        def forward(self, image0, mask0, image1, mask1, threshold):
            """:meth:`AffineFormer.match_features` with one sentinel match (cell 0 -> cell 0, score -1)
            refined beside the real ones and dropped after: ONNX Runtime's convolutions fail on an empty
            batch, so the refiner must never see K = 0 (the eager network returns early instead)."""
            net = self.net
            batch = {"image0": image0, "image1": image1, "mask0": mask0, "mask1": mask1}
            feats = net.extract(batch, keep_sim=False, dense=False)
            mt = net.coarse_matches(feats, threshold)
            zero = mt["b_ids"].new_zeros(1)
            b, i, j = (torch.cat([mt[k], zero]) for k in ("b_ids", "i_ids", "j_ids"))
            scores = torch.cat([mt["scores"], mt["scores"].new_full((1,), -1.0)])
            ref = net.refine(feats, b, i, j)
            keep = scores >= 0
            kp1 = clamp_to_image(ref["keypoints1"], *feats["image_hw1"])
            return ref["keypoints0"][keep], kp1[keep], scores[keep]

    return PairGraph(model).eval()


def export_onnx(
    output: str | os.PathLike,
    variant: str = "light",
    weights: str | os.PathLike | None = "default",
    opset: int = DEFAULT_OPSET,
    fine_iterations: int | None = None,
) -> Path:
    """Export ``variant`` with ``weights`` ("default", None for the seeded random init, or a path) to
    ``output`` (written atomically; never a partial file). ``fine_iterations``: refinement passes baked
    into the graph (default: the weights' validated value). Returns the written path."""
    require_onnx("export")
    import torch
    from torch.export import Dim

    from ..io import atomic_output, check_output_path
    from ..weights import build_model, matcher_defaults, resolve_weights
    from .matcher import INIT_SEED

    check_output_path(output)
    if not 7 <= int(opset) <= 30:
        raise UserError(f"opset must lie in 7..30, got {opset}")
    path = resolve_weights(variant, weights)
    overrides = {} if fine_iterations is None else {"fine_iterations": int(fine_iterations)}
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(INIT_SEED)
        model = build_model(variant=variant, weights=path, **overrides)
    model = model.eval().fold_batchnorm().to("cpu")
    graph = _graph_module(model)
    # example sizes that differ in both sides, so that no branch specialises on equal shapes
    h0, w0, h1, w1 = 256, 320, 288, 352
    args = (
        torch.rand(1, 1, h0, w0),
        torch.ones(1, h0, w0, dtype=torch.bool),
        torch.rand(1, 1, h1, w1),
        torch.ones(1, h1, w1, dtype=torch.bool),
        torch.tensor(float(model.config.match_threshold)),
    )
    top = MAX_SIDE // 32
    dims = [Dim(name, min=1, max=top) * 32 for name in ("H0", "W0", "H1", "W1")]
    shapes = (
        {2: dims[0], 3: dims[1]},
        {1: dims[0], 2: dims[1]},
        {2: dims[2], 3: dims[3]},
        {1: dims[2], 2: dims[3]},
        None,
    )
    defaults = {
        "match_threshold": float(model.config.match_threshold),
        "fine_iterations": int(model.config.fine_iterations),
        **matcher_defaults(path),
    }
    record = {
        "format": "affineformer-onnx",
        "version": 1,
        "variant": variant,
        "weights": None if path is None else Path(path).name,
        "inference": defaults,
        "config": model.config.to_dict(),
        "opset": int(opset),
        "inputs": list(INPUT_NAMES),
        "outputs": list(OUTPUT_NAMES),
        "max_side": MAX_SIDE,
        "torch": torch.__version__,
    }
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            graph,
            args,
            dynamo=True,
            dynamic_shapes=shapes,
            opset_version=int(opset),
            input_names=list(INPUT_NAMES),
            output_names=list(OUTPUT_NAMES),
            verbose=False,
        )
    proto = program.model_proto
    del proto.metadata_props[:]
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(record)
    import onnx

    with atomic_output(output) as tmp:
        onnx.save(proto, str(tmp))
    return Path(output)


def read_metadata(path: str | os.PathLike) -> dict:
    """The :data:`METADATA_KEY` record of an exported file (:class:`UserError` when unreadable)."""
    session = _session(path)
    return _record(session, path)


def _session(path: str | os.PathLike, threads: int | None = None, providers: list[str] | None = None):
    require_onnx("runtime")
    import onnxruntime as ort

    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: no such ONNX file")
    options = ort.SessionOptions()
    options.log_severity_level = 3
    if threads:
        options.intra_op_num_threads = int(threads)
    try:
        return ort.InferenceSession(str(p), options, providers=providers or ["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own Fail / InvalidProtobuf / InvalidGraph types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"{p}: not a readable ONNX model ({first[:160]})") from None


def _record(session, path) -> dict:
    meta = session.get_modelmeta().custom_metadata_map
    try:
        record = json.loads(meta[METADATA_KEY])
    except (KeyError, ValueError):
        raise UserError(f"{path}: an ONNX file without affineformer metadata (export it with "
                        "'affineformer export onnx')") from None
    names = [i.name for i in session.get_inputs()]
    if names != list(INPUT_NAMES):
        raise UserError(f"{path}: its inputs {names} are not those of an affineformer graph")
    return record


class OnnxNetwork:
    """An exported graph run by ONNX Runtime, called like :class:`~affineformer.model.AffineFormer`.

    ``network(batch)`` takes the torch network's batch dict (``image0``/``image1`` ``(B, 1, H, W)``,
    optional ``mask0``/``mask1`` ``(B, H, W)``; any size: padded here to multiples of 32 as the torch
    network pads; ``features*`` keys are ignored) and returns torch tensors ``keypoints0``,
    ``keypoints1``, ``confidence``, ``batch_indexes`` (the pairs of a batch run one by one).
    ``config``: the exported :class:`~affineformer.model.config.ModelConfig`; its ``match_threshold``
    is fed to the graph at each call, so it may be changed like the torch network's.
    """

    def __init__(self, path: str | os.PathLike, threads: int | None = None, device=None) -> None:
        from ..model.config import config_from_dict

        providers = None
        if device is not None and getattr(device, "type", str(device)) == "cuda":
            import onnxruntime as ort

            if "CUDAExecutionProvider" not in ort.get_available_providers():
                raise UserError(
                    "this onnxruntime has no CUDA provider: install onnxruntime-gpu or use --device cpu"
                )
            providers = ["CUDAExecutionProvider", "CPUExecutionProvider"]
        self.path = Path(path)
        self.session = _session(path, threads, providers)
        self.record = _record(self.session, path)
        self.config = config_from_dict(self.record["config"])
        self.inference_defaults: dict = dict(self.record.get("inference", {}))
        self.variant: str = self.record.get("variant", self.config.variant)

    def with_threshold(self, threshold: float) -> OnnxNetwork:
        """Set the coarse threshold fed to the graph (checked like the torch network's option)."""
        self.config = self.config.replace(match_threshold=float(threshold))
        return self

    def __call__(
        self, batch: dict, return_intermediates: bool = False, return_features: bool = False
    ) -> dict:
        import torch

        if return_intermediates:
            raise UserError(
                "the ONNX Runtime backend returns no intermediates (--plot-affine): use the torch backend"
            )
        img0, img1 = batch["image0"], batch["image1"]
        outs: dict[str, list] = {k: [] for k in (*OUTPUT_NAMES, "batch_indexes")}
        threshold = np.asarray(self.config.match_threshold, dtype=np.float32)
        for b in range(img0.shape[0]):
            feeds = {"threshold": threshold}
            sizes = []
            for side, img in ((0, img0), (1, img1)):
                mask = batch.get(f"mask{side}")
                arr, valid, hw = _padded(img[b : b + 1], None if mask is None else mask[b : b + 1])
                feeds[f"image{side}"], feeds[f"mask{side}"] = arr, valid
                sizes.append(hw)
            k0, k1, conf = self.session.run(list(OUTPUT_NAMES), feeds)
            h1, w1 = sizes[1]
            k1 = np.stack([k1[:, 0].clip(0, w1 - 1), k1[:, 1].clip(0, h1 - 1)], axis=-1)
            outs["keypoints0"].append(k0)
            outs["keypoints1"].append(k1)
            outs["confidence"].append(conf)
            outs["batch_indexes"].append(np.full(len(k0), b, dtype=np.int64))
        return {k: torch.from_numpy(np.concatenate(v)).to(img0.device) for k, v in outs.items()}


def _padded(image, mask) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """``(1, 1, H, W)`` torch image (and ``(1, H, W)`` mask or None) -> the graph's ``(1, 1, Hp, Wp)``
    float32 and ``(1, Hp, Wp)`` bool, padded as the torch network pads
    (:func:`affineformer.model.affineformer.pad_image`), and the unpadded ``(H, W)``."""
    from ..model.affineformer import DIVISOR, pad_image

    h, w = image.shape[-2:]
    if max(-(-h // DIVISOR), -(-w // DIVISOR)) * DIVISOR > MAX_SIDE:
        raise UserError(
            f"an exported graph takes image sides up to {MAX_SIDE} px, got {w}x{h}: use a smaller max_size"
        )
    padded, valid = pad_image(image.detach().float().cpu(), None if mask is None else mask.detach().cpu())
    return padded.numpy(), valid.numpy(), (h, w)


def cached_export(variant: str, weights: str | os.PathLike | None) -> Path:
    """The ONNX file of ``variant`` / ``weights`` in ``$AFFINEFORMER_CACHE`` (default
    ``~/.cache/affineformer``) ``/onnx``, exported on first use (about a minute on a CPU)."""
    import hashlib

    import torch

    from ..weights import resolve_weights

    path = resolve_weights(variant, weights)
    digest = hashlib.sha256()
    digest.update(f"{variant}|{torch.__version__}|{DEFAULT_OPSET}".encode())
    if path is not None:
        digest.update(Path(path).read_bytes())
    root = Path(os.environ.get("AFFINEFORMER_CACHE", "~/.cache/affineformer")).expanduser() / "onnx"
    target = root / f"affineformer-{variant}-{digest.hexdigest()[:16]}.onnx"
    if not target.is_file():
        root.mkdir(parents=True, exist_ok=True)
        logger.warning("note: exporting the %s network to %s for ONNX Runtime (once)", variant, target)
        export_onnx(target, variant, weights)
    return target
