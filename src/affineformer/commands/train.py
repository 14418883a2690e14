"""``affineformer train``: train or fine-tune a model from a YAML recipe (Lightning)."""

from __future__ import annotations

import argparse

EPILOG = """\
examples:
  affineformer train --config configs/synthetic-light.yaml --output runs/synth --max-steps 40
  affineformer train --config configs/synthetic-light.yaml --output runs/synth --resume --max-steps 50
  affineformer train --config configs/megadepth-full.yaml --output runs/md --devices 8 --accelerator gpu
  affineformer train --config configs/scannet-light.yaml --output runs/sn --devices 8 --num-nodes 2
  affineformer train --config configs/synthetic-light.yaml --output runs/ft --init-weights w.safetensors
  affineformer train --export-weights light.safetensors --output runs/synth   # export only

--max-steps counts optimizer steps in total: resuming a 40-step run with --max-steps 50 trains 10
more. --resume continues from DIR/checkpoints/last.ckpt (weights, optimizer, LR schedule, step).
Logs: DIR/logs/version_*/metrics.csv (step, loss, loss_ce, loss_f, loss_cs, loss_flow, lr).
--export-weights writes the final model as fp16 safetensors (loadable with
build_model(variant, weights=PATH)); without --config it exports DIR's last checkpoint only.
Dataset paths in the configs come from environment variables (MEGADEPTH_ROOT, MEGADEPTH_INDEX,
SCANNET_ROOT, SCANNET_INDEX, AFFINEFORMER_PHOTOS), e.g. MEGADEPTH_ROOT=/data/megadepth affineformer ...
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="train a model from a YAML config",
        description="Train AffineFormer with the paper's losses and schedule (PyTorch Lightning).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", metavar="YAML", help="training recipe (see configs/)")
    p.add_argument("--output", required=True, metavar="DIR", help="run folder: checkpoints, logs, config")
    p.add_argument("--max-steps", type=int, metavar="N", help="total optimizer steps (overrides the config)")
    p.add_argument("--max-minutes", type=float, metavar="MIN",
                   help="wall-clock budget: stop cleanly after MIN minutes (checkpoint written)")
    p.add_argument("--resume", action="store_true", help="continue from DIR/checkpoints/last.ckpt")
    p.add_argument("--devices", metavar="N", help="devices per node (int or 'auto'; default from the config)")
    p.add_argument("--num-nodes", type=int, metavar="M", help="number of nodes for DDP")
    p.add_argument("--accelerator", choices=("auto", "cpu", "gpu"), help="default from the config (auto)")
    p.add_argument("--precision", help="Lightning precision, e.g. bf16-mixed, 32-true (default: auto)")
    p.add_argument("--init-weights", metavar="PATH", help="initial model weights (.safetensors or .ckpt)")
    p.add_argument("--export-weights", metavar="PATH", help="write the final weights as fp16 safetensors")
    p.set_defaults(func=run)


def _devices(value: str | None):
    from ..errors import UserError

    if value is None or value == "auto":
        return value
    try:
        n = int(value)
    except ValueError:
        raise UserError(f"--devices must be an integer or 'auto', got {value!r}") from None
    if n < 1:
        raise UserError("--devices must be >= 1")
    return n


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..errors import UserError

    if args.config is None:
        if args.export_weights is None:
            raise UserError("--config is required (or --export-weights alone: export DIR's last checkpoint)")
        from ..training import export_weights
        from ..training.run import LAST, checkpoint_dir

        last = checkpoint_dir(args.output) / LAST
        if not last.is_file():
            raise UserError(f"no checkpoint to export: {last} does not exist")
        print(f"exported {export_weights(last, args.export_weights)}")
        return 0

    from ..training import load_config, train

    cfg = load_config(args.config)
    changes = {}
    if args.max_steps is not None:
        if args.max_steps < 1:
            raise UserError("--max-steps must be >= 1")
        changes["max_steps"] = args.max_steps
    if args.max_minutes is not None:
        if args.max_minutes <= 0:
            raise UserError("--max-minutes must be > 0")
        changes["max_minutes"] = args.max_minutes
    devices = _devices(args.devices)
    if devices is not None:
        changes["devices"] = devices
    if args.num_nodes is not None:
        if args.num_nodes < 1:
            raise UserError("--num-nodes must be >= 1")
        changes["num_nodes"] = args.num_nodes
    if args.accelerator is not None:
        changes["accelerator"] = args.accelerator
    if args.precision is not None:
        changes["precision"] = args.precision
    if changes:
        cfg = cfg.replace("trainer", **changes)
    if args.init_weights is not None and not Path(args.init_weights).is_file():
        raise UserError(f"--init-weights file not found: {args.init_weights}")
    last = train(cfg, args.output, resume=args.resume, init_weights=args.init_weights,
                 export_path=args.export_weights)
    if _is_rank_zero():  # DDP runs this command once per process
        print(f"last checkpoint: {last}")
        if args.export_weights:
            print(f"exported weights: {args.export_weights}")
    return 0


def _is_rank_zero() -> bool:
    from lightning.pytorch.utilities import rank_zero_only

    return getattr(rank_zero_only, "rank", 0) == 0
