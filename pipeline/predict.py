"""`dasp predict`: a trained depth net on a user's own images, folders, videos or buckets.

Monodepth2's ``test_simple.py`` look: for every input frame, depth (16-bit PNG in KITTI's
encoding, metres x 256 with 0 for no value, and/or ``.npy`` float32) and a magma-coloured
disparity preview, under ``--out`` mirroring the input tree; a video's frames go in a folder of
their own, optionally with an ``.mp4`` of image and depth side by side. Every file is written
whole or not at all (``storage.atomic_write_bytes``), and ``predictions.json`` (the model, its
identity, whether the depth is metric, every file and every skipped input) is written last.
"""

from __future__ import annotations

import datetime as dt
import fnmatch
import io
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import torch

from dasp.inference import DepthPredictor
from pipeline import storage

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm")
KITTI_SCALE = 256.0  # KITTI's depth PNG: uint16 metres x 256, 0 = no value
FORMATS = ("png16", "npy", "both")


class PredictError(ValueError):
    """Bad input or output for `dasp predict`: the message names the file."""


@dataclass
class Frame:
    name: str  # output name relative to --out, without suffix (input tree mirrored)
    image: torch.Tensor  # 3 x H x W in [0, 1]


@dataclass
class PredictSummary:
    model: str
    model_id: str
    scale: str  # metric | relative
    files: list[str] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    frames: int = 0
    seconds: float = 0.0


# ---------------------------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------------------------


def list_inputs(url: str, pattern: str | None = None) -> tuple[str, list[str]]:
    """(the root outputs are named against, the image and video files under ``url``, sorted):
    one file, or a folder searched recursively (local or any fsspec URL), filtered by ``pattern``."""
    fs, path = storage.fs_for(url)
    try:
        is_dir = fs.isdir(path)
        if not is_dir and not fs.exists(path):
            raise PredictError(f"{url}: no such file or folder")
    except PredictError:
        raise
    except Exception as err:  # noqa: BLE001 - a store that refuses the listing
        raise PredictError(f"{url}: cannot be read ({type(err).__name__}: {err})") from None
    if not is_dir:
        return url.rsplit("/", 1)[0] if "/" in url else ".", [url]
    root = url.rstrip("/")
    found = []
    for entry in sorted(fs.find(path)):
        rel = entry[len(path.rstrip("/")) + 1:]
        if not rel.lower().endswith(IMAGE_SUFFIXES + VIDEO_SUFFIXES):
            continue
        if pattern and not fnmatch.fnmatch(rel, pattern):
            continue
        found.append(f"{root}/{rel}")
    if not found:
        raise PredictError(f"{url}: no image or video files in it"
                           + (f" matching {pattern!r}" if pattern else "")
                           + f" (images: {', '.join(IMAGE_SUFFIXES)}; videos: {', '.join(VIDEO_SUFFIXES)})")
    return root, found


def _relative_stem(root: str, url: str) -> str:
    rel = url[len(root.rstrip("/")) + 1:] if url.startswith(root.rstrip("/") + "/") else url.rsplit("/", 1)[-1]
    return rel.rsplit(".", 1)[0]


def read_image(url: str) -> torch.Tensor:
    """3 x H x W float in [0, 1]; a file PIL cannot read whole is a PredictError naming it."""
    from PIL import Image

    try:
        data = storage.read_bytes(url)
        with Image.open(io.BytesIO(data)) as img:
            img.load()  # a truncated file fails here, not later
            rgb = np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0
    except (OSError, ValueError, SyntaxError) as err:
        raise PredictError(f"{url}: not a readable image ({err})") from None
    return torch.from_numpy(rgb).permute(2, 0, 1).contiguous()


def read_video(url: str) -> Iterator[torch.Tensor]:
    """A video's frames, one by one (PyAV, which brings its own FFmpeg)."""
    import av

    try:
        with storage.open_url(url, "rb") as f, av.open(f) as container:
            for frame in container.decode(video=0):
                rgb = frame.to_ndarray(format="rgb24").astype(np.float32) / 255.0
                yield torch.from_numpy(rgb).permute(2, 0, 1).contiguous()
    except (av.FFmpegError, OSError, ValueError) as err:
        raise PredictError(f"{url}: not a video PyAV can decode ({err})") from None


def video_rate(url: str) -> float:
    import av

    with storage.open_url(url, "rb") as f, av.open(f) as container:
        rate = container.streams.video[0].average_rate
    return float(rate) if rate else 10.0


# ---------------------------------------------------------------------------------------------
# Outputs
# ---------------------------------------------------------------------------------------------


def depth_png16(depth: np.ndarray, text: dict[str, str]) -> bytes:
    """KITTI's encoding: uint16 of metres x 256 (0 = no value), with ``text`` as PNG text chunks."""
    from PIL import Image, PngImagePlugin

    encoded = np.clip(np.round(depth * KITTI_SCALE), 0, 65535).astype(np.uint16)
    encoded[~np.isfinite(depth)] = 0
    info = PngImagePlugin.PngInfo()
    for k, v in text.items():
        info.add_text(k, v)
    buf = io.BytesIO()
    Image.fromarray(encoded).save(buf, format="PNG", pnginfo=info)
    return buf.getvalue()


def read_depth_png16(data: bytes) -> tuple[np.ndarray, dict]:
    """The depth (metres; NaN where 0) and the text chunks of a :func:`depth_png16` file."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as img:
        raw = np.asarray(img, dtype=np.float32)
        text = dict(img.text)
    depth = raw / KITTI_SCALE
    depth[raw == 0] = np.nan
    return depth, text


def npy_bytes(depth: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, depth.astype(np.float32))
    return buf.getvalue()


def disparity_rgb(disp: np.ndarray) -> np.ndarray:
    """Monodepth2's preview: magma over the disparity, clipped at its 95th percentile."""
    import matplotlib

    vmax = float(np.percentile(disp, 95)) or 1.0
    vmin = float(disp.min())
    norm = np.clip((disp - vmin) / max(vmax - vmin, 1e-12), 0, 1)
    return (matplotlib.colormaps["magma"](norm)[..., :3] * 255).astype(np.uint8)


def jpeg_bytes(rgb: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=92)
    return buf.getvalue()


def write_side_by_side(url: str, frames: list[np.ndarray], rate: float) -> None:
    """An H.264 .mp4 of (image | disparity preview) frames, written whole (a temp file, then moved)."""
    import tempfile

    import av

    with tempfile.TemporaryDirectory(prefix="dasp-video-") as tmp:
        local = f"{tmp}/video.mp4"
        with av.open(local, "w") as container:
            stream = container.add_stream("libx264", rate=round(rate) or 10)
            h, w = frames[0].shape[:2]
            stream.height, stream.width = h - h % 2, w - w % 2
            stream.pix_fmt = "yuv420p"
            for rgb in frames:
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb[: h - h % 2, : w - w % 2]), format="rgb24")
                container.mux(stream.encode(frame))
            container.mux(stream.encode())
        with open(local, "rb") as f:
            storage.atomic_write_bytes(url, f.read())


# ---------------------------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------------------------


def model_identity(model: str, local_path: str) -> str:
    """The model's identity in the metadata: its URI where it is an MLflow one, else the hash
    the priors record for a teacher (:func:`pipeline.checkpoint.depth_model_sha256`: a checkpoint's model
    config and depth-net weights, or a Monodepth2 release's weight files)."""
    from pipeline.checkpoint import MLFLOW_MODEL_SCHEMES, depth_model_sha256

    return model if model.startswith(MLFLOW_MODEL_SCHEMES) else "sha256:" + depth_model_sha256(local_path)


class Writer:
    """Writes one frame's outputs under ``out`` and records them."""

    def __init__(self, out: str, fmt: str, summary: PredictSummary):
        self.out, self.fmt, self.summary = out.rstrip("/"), fmt, summary
        self.text = {"dasp.model": summary.model_id, "dasp.scale": summary.scale,
                     "dasp.encoding": f"depth in metres x {KITTI_SCALE:g}, 0 = no value"}

    def __call__(self, name: str, depth: np.ndarray, disp: np.ndarray) -> None:
        outputs = {}
        if self.fmt in ("png16", "both"):
            outputs[f"{name}_depth.png"] = depth_png16(depth, self.text)
        if self.fmt in ("npy", "both"):
            outputs[f"{name}_depth.npy"] = npy_bytes(depth)
        outputs[f"{name}_disp.jpeg"] = jpeg_bytes(disparity_rgb(disp))
        for rel, data in outputs.items():
            storage.atomic_write_bytes(f"{self.out}/{rel}", data)
            self.summary.files.append(rel)


def _batches(frames: Iterator[Frame], size: int) -> Iterator[list[Frame]]:
    """Consecutive frames of one image size, ``size`` at most."""
    batch: list[Frame] = []
    for frame in frames:
        if batch and (len(batch) == size or batch[0].image.shape != frame.image.shape):
            yield batch
            batch = []
        batch.append(frame)
    if batch:
        yield batch


def predict_frames(predictor: DepthPredictor, frames: Iterator[Frame], batch_size: int, write,
                   progress=None, keep=None) -> int:
    """Predict every frame (batched on the predictor's device) and hand each to ``write``;
    ``keep(frame, disp)`` sees each too (the side-by-side video). Returns the frame count."""
    count = 0
    for batch in _batches(frames, batch_size):
        depth, disp = predictor(torch.stack([f.image for f in batch]))
        for frame, d, s in zip(batch, depth[:, 0].cpu().numpy(), disp[:, 0].cpu().numpy(), strict=True):
            write(frame.name, d, s)
            if keep is not None:
                keep(frame, s)
        count += len(batch)
        if progress is not None:
            progress.update(len(batch))
    return count


@dataclass
class PredictOptions:
    """How `dasp predict` runs (its flags)."""

    fmt: str = "png16"  # png16 | npy | both
    batch_size: int = 8
    on_error: str = "fail"  # fail | skip
    video_out: bool = False
    progress: bool = True
    ray: bool = False  # images on a Ray Data actor pool (videos stay in this process)
    ray_address: str | None = None
    actors: int = 2
    tracking_uri: str | None = None  # where an actor resolves a models:/ or runs:/ model


class PredictActor:
    """A Ray Data actor of ``dasp predict --ray``: loads the model once (from its URI, so an actor
    on another node fetches it too), then predicts and writes every image of its batches."""

    def __init__(self, model: str, model_id: str, root: str, out: str, opts: dict):
        from pipeline.checkpoint import fetched

        self.opts = PredictOptions(**opts)
        with fetched(model, tracking_uri=self.opts.tracking_uri) as local:
            self.predictor = DepthPredictor.load(local)
        self.model, self.model_id, self.root, self.out = model, model_id, root, out

    def __call__(self, batch: dict) -> dict:
        summary = PredictSummary(self.model, self.model_id, "metric" if self.predictor.metric else "relative")
        write = Writer(self.out, self.opts.fmt, summary)
        for url in batch["url"]:
            url = str(url)
            try:
                summary.frames += predict_frames(self.predictor, iter([Frame(_relative_stem(self.root, url),
                                                                             read_image(url))]), 1, write)
            except PredictError as err:  # handed back, so that the driver says it in one line
                summary.skipped.append({"input": url, "error": str(err)})
        return {"files": [json.dumps(summary.files)], "skipped": [json.dumps(summary.skipped)],
                "frames": [summary.frames]}


def _predict_on_ray(model: str, model_id: str, images: list[str], root: str, out: str, opts: PredictOptions,
                    summary: PredictSummary) -> None:
    import ray

    from pipeline.cluster import runtime

    started = runtime.start_ray(opts.ray_address)
    try:
        ds = ray.data.from_items([{"url": u} for u in images], override_num_blocks=min(len(images), 4 * opts.actors))
        ds = ds.map_batches(PredictActor, fn_constructor_args=(model, model_id, root, out, opts.__dict__),
                            batch_size=opts.batch_size, compute=ray.data.ActorPoolStrategy(size=opts.actors),
                            num_cpus=1)
        for row in ds.take_all():
            summary.files += json.loads(row["files"])
            summary.skipped += json.loads(row["skipped"])
            summary.frames += int(row["frames"])
    finally:
        if started:
            ray.shutdown()
    if summary.skipped and opts.on_error != "skip":
        raise PredictError(summary.skipped[0]["error"])


def run_predict(predictor: DepthPredictor, model: str, model_id: str, inputs: list[str], root: str, out: str,
                opts: PredictOptions | None = None) -> PredictSummary:
    """Predict every input under ``out``; ``on_error: skip`` counts and lists unreadable inputs."""
    from tqdm import tqdm

    opts = opts or PredictOptions()
    if opts.fmt not in FORMATS:
        raise PredictError(f"--format {opts.fmt!r}: expected one of {', '.join(FORMATS)}")
    storage.check_writable(out)
    summary = PredictSummary(model, model_id, "metric" if predictor.metric else "relative")
    write = Writer(out, opts.fmt, summary)
    started = time.perf_counter()
    if opts.ray:
        images = [u for u in inputs if not u.lower().endswith(VIDEO_SUFFIXES)]
        if images:
            _predict_on_ray(model, model_id, images, root, out, opts, summary)
        inputs = [u for u in inputs if u.lower().endswith(VIDEO_SUFFIXES)]
    # disable=None: no bar where stderr is not a terminal (a log file gets no \r updates)
    bar = tqdm(total=None, unit="frame", desc="predict", disable=None if opts.progress else True, dynamic_ncols=True)
    for url in inputs:
        stem = _relative_stem(root, url)
        try:
            if url.lower().endswith(VIDEO_SUFFIXES):
                frames_kept: list[np.ndarray] = []

                def keep(frame: Frame, disp: np.ndarray, kept=frames_kept) -> None:
                    image = (frame.image.permute(1, 2, 0).numpy() * 255).astype(np.uint8)
                    kept.append(np.concatenate([image, disparity_rgb(disp)], axis=1))

                frames = (Frame(f"{stem}/frame_{i:06d}", image) for i, image in enumerate(read_video(url)))
                n = predict_frames(predictor, frames, opts.batch_size, write, bar, keep if opts.video_out else None)
                if n == 0:
                    raise PredictError(f"{url}: a video without frames")
                if opts.video_out:
                    write_side_by_side(f"{out.rstrip('/')}/{stem}_depth.mp4", frames_kept, video_rate(url))
                    summary.files.append(f"{stem}_depth.mp4")
            else:
                n = predict_frames(predictor, iter([Frame(stem, read_image(url))]), opts.batch_size, write, bar)
            summary.frames += n
        except PredictError as err:
            if opts.on_error != "skip":
                raise
            summary.skipped.append({"input": url, "error": str(err)})
    bar.close()
    summary.seconds = time.perf_counter() - started
    manifest = {"model": model, "model_id": model_id, "scale": summary.scale, "format": opts.fmt,
                "frames": summary.frames, "seconds": round(summary.seconds, 3),
                "written": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
                "files": sorted(summary.files), "skipped": summary.skipped}
    storage.atomic_write_bytes(f"{out.rstrip('/')}/predictions.json", json.dumps(manifest, indent=1).encode())
    return summary
