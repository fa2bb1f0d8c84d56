"""`dasp predict` (a trained model on your own images, folders, videos or buckets) and
`dasp export` (the depth net as ONNX, TorchScript or torch.export's pt2, parity checked)."""

from __future__ import annotations

import os

EXAMPLES_PREDICT = """examples:
  dasp predict --model demo_runs/dasp/checkpoint.pt --out preds my_frames/
  dasp predict --model models:/dasp-night@champion --out s3://bucket/preds s3://bucket/frames/ --format both
  dasp predict --model runs:/RUN_ID/model --out preds drive.mp4 --video-out"""


def register(sub) -> None:
    import argparse

    p = sub.add_parser("predict", help="Depth for your own images, folders, videos or s3:// prefixes.",
                       epilog=EXAMPLES_PREDICT, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", help="An image, a video (.mp4 ...), or a folder or fsspec prefix (searched recursively).")
    p.add_argument("--model", required=True, help="checkpoint.pt or its folder, a Monodepth2 release folder, "
                   "s3://..., models:/NAME/VERSION, models:/NAME@ALIAS or runs:/RUN_ID/model.")
    p.add_argument("--out", required=True, help="Output folder (local or s3://), mirroring the input tree.")
    p.add_argument("--format", default="png16", choices=["png16", "npy", "both"],
                   help="Depth as 16-bit PNG (KITTI: metres x 256, 0 = none), .npy float32, or both (default png16).")
    p.add_argument("--glob", default=None, help="Only the files of a folder whose relative path matches, e.g. '*.png'.")
    p.add_argument("--batch-size", type=int, default=8, help="Frames per forward pass (default 8).")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 ... (default: cuda where there is one).")
    p.add_argument("--on-error", default="fail", choices=["fail", "skip"],
                   help="An unreadable input: stop (default), or skip it, count it and list it in predictions.json.")
    p.add_argument("--video-out", action="store_true", help="For a video, also an .mp4 of image and depth side by side.")
    p.add_argument("--tracking-uri", default=None, help="MLflow server of a models:/ or runs:/ model "
                   "(default: $MLFLOW_TRACKING_URI, else the demo's sqlite store).")
    p.add_argument("--quiet", action="store_true", help="No progress bar.")
    p.add_argument("--ray", action="store_true", help="Images on a Ray Data actor pool, as the teacher job "
                   "(videos stay in this process); --address joins a cluster.")
    p.add_argument("--address", default=None, help="Ray cluster address for --ray (default: start a local Ray).")
    p.add_argument("--actors", type=int, default=2, help="Ray Data actors for --ray (default 2).")
    p.set_defaults(func=run_predict_command)

    e = sub.add_parser("export", help="The depth net as ONNX, TorchScript or pt2, with its parity printed.")
    e.add_argument("--model", required=True, help="As dasp predict takes it.")
    e.add_argument("--format", required=True, choices=["onnx", "torchscript", "pt2"])
    e.add_argument("--out", required=True, help="The file to write (local).")
    e.add_argument("--height", type=int, default=None, help="Input height (default: the training size).")
    e.add_argument("--width", type=int, default=None, help="Input width (default: the training size).")
    e.add_argument("--dynamic", action="store_true", help="Batch size dynamic (ONNX and pt2; TorchScript always is).")
    e.add_argument("--tracking-uri", default=None, help="MLflow server of a models:/ or runs:/ model.")
    e.set_defaults(func=run_export_command)


def _load(model: str, tracking_uri: str | None, device: str | None):
    from dasp.inference import DepthPredictor
    from pipeline.checkpoint import fetched
    from pipeline.config import default_tracking_uri
    from pipeline.predict import model_identity

    with fetched(model, tracking_uri=tracking_uri or default_tracking_uri()) as local:
        predictor = DepthPredictor.load(local, device=device)
        return predictor, model_identity(model, local)


def run_predict_command(args) -> int:
    from pipeline.config import ConfigError
    from pipeline.predict import PredictError, PredictOptions, list_inputs, run_predict

    if args.batch_size < 1:
        raise ConfigError(f"--batch-size {args.batch_size}: must be 1 or more")
    from pipeline.checkpoint import is_remote
    from pipeline.config import default_tracking_uri

    # Absolute local paths: Ray's actors (--ray) need not share this process's working folder.
    model = args.model if is_remote(args.model) else os.path.abspath(args.model)
    source = args.input if "://" in args.input else os.path.abspath(args.input)
    out = args.out if "://" in args.out else os.path.abspath(args.out)
    try:
        root, inputs = list_inputs(source, args.glob)
        predictor, model_id = _load(model, args.tracking_uri, args.device)
        opts = PredictOptions(fmt=args.format, batch_size=args.batch_size, on_error=args.on_error,
                              video_out=args.video_out, progress=not args.quiet, ray=args.ray,
                              ray_address=args.address, actors=args.actors,
                              tracking_uri=args.tracking_uri or default_tracking_uri())
        summary = run_predict(predictor, args.model, model_id, inputs, root, out, opts)
    except PredictError as err:
        raise ConfigError(str(err)) from None
    fps = summary.frames / max(summary.seconds, 1e-9)
    print(f"predicted {summary.frames} frame(s) from {len(inputs)} input(s) in {summary.seconds:.1f} s "
          f"({fps:.1f} frames/s on {predictor.device}); depth is {summary.scale}"
          + (" (metres)" if summary.scale == "metric" else " (scale unknown: the model had no metric supervision)")
          + f"; {len(summary.files)} files under {args.out}, listed in {args.out.rstrip('/')}/predictions.json")
    if summary.skipped:
        print(f"skipped {len(summary.skipped)} unreadable input(s):")
        for item in summary.skipped:
            print(f"  {item['error']}")
    return 0


def run_export_command(args) -> int:
    from dasp.inference import export_depth_net

    predictor, model_id = _load(args.model, args.tracking_uri, "cpu")
    height = args.height or predictor.height
    width = args.width or predictor.width
    partial = f"{args.out}.partial"  # renamed into place once written and checked: never half a file
    try:
        error = export_depth_net(predictor.depth_net, partial, args.format, height, width, dynamic=args.dynamic)
        os.replace(partial, args.out)
    finally:
        if os.path.exists(partial):
            os.remove(partial)
    print(f"exported {model_id} as {args.format} ({height}x{width}, batch {'dynamic' if args.dynamic or args.format == 'torchscript' else 1}) "
          f"to {args.out}; parity with PyTorch on random images: max |error| of the disparity {error:.2e}")
    return 0
