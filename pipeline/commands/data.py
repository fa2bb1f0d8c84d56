"""`dasp data`: make, inspect and verify shard datasets.

    dasp data synth [--config X.yaml] --out URL [--overwrite] [--preview out.png] [key=value ...]
    dasp data inspect URL [--sheet out.png] [-n N] [--seed S]
    dasp data verify URL

``key=value`` overrides set fields of ``pipeline.sources.synthetic.SyntheticConfig``
(values parsed as YAML; see :mod:`pipeline.overrides`). The real-dataset converters add
their own subcommands through ``pipeline.commands.data_real.add_real_dataset_commands``.
"""

from __future__ import annotations

import io
import json
import random
import sys
from typing import Any

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("data", help="Make, inspect and verify shard datasets.")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
    dsub = p.add_subparsers(dest="data_command", metavar="DATA_COMMAND")

    s = dsub.add_parser("synth", help="Render the synthetic day/night driving dataset into shards.")
    s.add_argument("--config", help="SyntheticConfig YAML (`dasp config defaults data` lists its keys); "
                   "defaults apply without one")
    s.add_argument("--out", required=True, help="dataset URL (local path, s3://bucket/prefix, ...)")
    s.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    s.add_argument("--preview", metavar="PNG", help="also write a contact sheet of day/night frames + depth")
    s.add_argument("overrides", nargs="*", metavar="key=value", help="SyntheticConfig overrides, e.g. height=96 width=320")
    s.set_defaults(func=run_synth)

    i = dsub.add_parser("inspect", help="Manifest summary, counts per split/domain, contact sheet.")
    i.add_argument("url", help="dataset URL")
    i.add_argument("--sheet", metavar="PNG", help="write a contact sheet of -n random samples")
    i.add_argument("-n", type=int, default=8, help="samples in the contact sheet (default 8)")
    i.add_argument("--seed", type=int, default=0, help="seed for picking the samples")
    i.set_defaults(func=run_inspect)

    v = dsub.add_parser("verify", help="Re-hash every shard against the manifest (exit 1 on mismatch).")
    v.add_argument("url", help="dataset URL")
    v.set_defaults(func=run_verify)

    from pipeline.commands.data_real import add_real_dataset_commands

    add_real_dataset_commands(dsub)


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 1


def _save_png(image: np.ndarray, path: str) -> None:
    from PIL import Image

    from pipeline import storage

    buf = io.BytesIO()
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(buf, format="PNG")
    storage.atomic_write_bytes(path, buf.getvalue())


# ------------------------------------------------------------------------------- synth


def run_synth(args) -> int:
    from pipeline.cluster import kinds
    from pipeline.overrides import OverrideError
    from pipeline.sources import synthetic

    try:
        cfg = kinds.get("data").load(args.config, args.overrides)  # a ConfigError: one line, exit 2
    except OverrideError as err:
        return _fail(str(err))
    print(f"generating synthetic dataset at {args.out}", flush=True)
    try:
        result = synthetic.generate_dataset(cfg, args.out, overwrite=args.overwrite)
    except FileExistsError as err:
        return _fail(str(err))
    counts = result.get("samples") if isinstance(result, dict) else None
    if counts:
        print(f"wrote {sum(counts.values())} samples to {args.out}")
        for name, n in sorted(counts.items()):
            print(f"  {name:<14} {n}")
    else:
        print(f"wrote {args.out}")
    if args.preview:
        synthetic.preview_sheet(cfg, args.preview)
        print(f"preview: {args.preview}")
    return 0


# ----------------------------------------------------------------------------- inspect


def run_inspect(args) -> int:
    from pipeline.shards import DatasetError, read_manifest

    try:
        manifest = read_manifest(args.url)
    except DatasetError as err:
        return _fail(str(err))
    total_bytes = sum(s.bytes for s in manifest.shards)
    print(f"dataset   {args.url}")
    print(f"kind      {manifest.kind}   schema v{manifest.schema_version}   created {manifest.created}")
    print(f"shards    {len(manifest.shards)}   samples {manifest.num_samples}   {total_bytes / 2**20:.1f} MiB")
    print("samples per split / domain:")
    for (split, domain), n in sorted(manifest.counts().items()):
        shards = len(manifest.select(split, domain))
        print(f"  {split:<6} {domain:<6} {n:>8}  in {shards} shard(s)")
    if manifest.config:
        text = json.dumps(manifest.config, sort_keys=True)
        print("config    " + (text if len(text) <= 400 else text[:400] + " ..."))
    if args.sheet:
        try:
            image = contact_sheet_of(args.url, manifest, args.n, args.seed)
        except Exception as err:  # noqa: BLE001 - report, do not crash the summary
            return _fail(f"cannot make the contact sheet: {err}")
        _save_png(image, args.sheet)
        print(f"contact sheet of {args.n} random samples: {args.sheet}")
    return 0


def pick_samples(dataset_url: str, manifest, n: int, seed: int = 0) -> list[dict[str, Any]]:
    """Raw samples at ``n`` random positions, reading only the shards (and shard heads)
    that hold them."""
    from pipeline.shards import iter_tar_samples, select_shards

    selected = select_shards(dataset_url, manifest)
    total = sum(s.num_samples for _, s in selected)
    chosen = sorted(random.Random(seed).sample(range(total), min(n, total)))
    out = []
    offset = 0
    for url, s in selected:
        want = [i - offset for i in chosen if offset <= i < offset + s.num_samples]
        offset += s.num_samples
        if not want:
            continue
        wanted = set(want)
        for idx, sample in enumerate(iter_tar_samples(url, 0, max(want) + 1)):
            if idx in wanted:
                out.append(sample)
    return out


def contact_sheet_of(dataset_url: str, manifest, n: int, seed: int = 0) -> np.ndarray:
    """One row per sample: its frames (and colourised depth) or its prior frames."""
    from pipeline.shards import ReaderConfig, decode_prior, decode_window
    from pipeline.viz import colorize_depth, contact_sheet

    cfg = ReaderConfig()
    rows: list[list[np.ndarray]] = []
    labels: list[list[str]] = []
    for raw in pick_samples(dataset_url, manifest, n, seed):
        short = "/".join(str(raw["__key__"]).split("/")[-2:])
        if manifest.kind == "windows":
            d = decode_window(raw, cfg)
            row = [(f.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for f in d["frames"]]
            lab = [f"frame {fid}" for fid in d["meta"]["frame_ids"]]
            if "depth" in d:
                depth = d["depth"][0].numpy()
                row.append(colorize_depth(depth, max_depth=float(max(depth.max(), 1e-3))))
                lab.append("depth (frame 0)")
        else:
            d = decode_prior(raw, cfg, None)
            prior = d["prior"][:, 0].numpy()
            row = [colorize_depth(p, max_depth=float(max(prior.max(), 1e-3))) for p in prior]
            lab = [f"prior {fid}" for fid in d["meta"]["frame_ids"]]
        lab[0] = f"{short} {lab[0]}"
        rows.append(row)
        labels.append(lab)
    if not rows:
        raise ValueError("the dataset has no samples")
    return contact_sheet(rows, labels=labels)


# ------------------------------------------------------------------------------ verify


def run_verify(args) -> int:
    from pipeline.shards import DatasetError, read_manifest, verify_dataset

    try:
        manifest = read_manifest(args.url)
        problems = verify_dataset(args.url)
    except DatasetError as err:
        return _fail(str(err))
    if problems:
        for p in problems:
            print(f"MISMATCH {p}", file=sys.stderr)
        print(f"{len(problems)} problem(s) in {len(manifest.shards)} shards of {args.url}", file=sys.stderr)
        return 1
    print(f"ok: {len(manifest.shards)} shards, {manifest.num_samples} samples match the manifest ({args.url})")
    return 0
