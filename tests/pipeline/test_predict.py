"""`dasp predict` and `dasp export` on the synthetic test frames, with a seeded random depth net."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dasp.inference import DepthPredictor
from pipeline.cli import main
from pipeline.predict import read_depth_png16, read_image
from tests.conftest import REPO_ROOT


@pytest.fixture(scope="module")
def test_frames(tiny_local_dataset, tmp_path_factory):
    """The synthetic dataset's night test frames as PNG files (two in a sub-folder), and a video of them."""
    import av
    from PIL import Image

    from pipeline.shards.loaders import eval_loader

    folder = tmp_path_factory.mktemp("frames")
    frames = []
    for batch in eval_loader(tiny_local_dataset, split="test", batch_size=4, domain="night"):
        center = batch["frames"][:, batch["frames"].shape[1] // 2] if batch["frames"].dim() == 5 else batch["frames"]
        frames += [(f.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for f in center]
        if len(frames) >= 5:
            break
    frames = frames[:5]
    (folder / "images" / "sub").mkdir(parents=True)
    for i, rgb in enumerate(frames):
        Image.fromarray(rgb).save(folder / "images" / ("sub" if i >= 3 else ".") / f"night_{i}.png")
    video = folder / "drive.mp4"
    with av.open(str(video), "w") as container:
        stream = container.add_stream("libx264", rate=10)
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        for rgb in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")))
        container.mux(stream.encode())
    return folder


def _predict(*args) -> int:
    try:
        return main(["predict", *map(str, args), "--quiet"])
    except SystemExit as stop:
        return stop.code


def test_a_folder_gives_one_depth_and_preview_per_image_equal_to_the_predictor(test_frames, random_teacher,
                                                                               tmp_path, capsys):
    out = tmp_path / "out"
    assert _predict("--model", random_teacher, "--out", out, "--format", "both", test_frames / "images") == 0
    printed = capsys.readouterr().out
    images = sorted((test_frames / "images").rglob("*.png"))
    assert len(images) == 5 and "predicted 5 frame(s) from 5 input(s)" in printed and "depth is relative" in printed
    predictor = DepthPredictor.load(random_teacher, device="cpu")
    for image in images:
        stem = out / image.relative_to(test_frames / "images").with_suffix("")
        npy = np.load(f"{stem}_depth.npy")
        ref = predictor(read_image(str(image))[None])[0][0, 0].numpy()
        assert npy.dtype == np.float32 and npy.shape == ref.shape
        np.testing.assert_allclose(npy, ref, rtol=1e-5, atol=1e-5)
        png, text = read_depth_png16(Path(f"{stem}_depth.png").read_bytes())
        assert np.nanmax(np.abs(png - ref)) <= 0.5 / 256 + 1e-6  # KITTI's 1/256 m quantisation
        assert text["dasp.scale"] == "relative" and text["dasp.model"].startswith("sha256:")
        assert Path(f"{stem}_disp.jpeg").stat().st_size > 0
    manifest = json.loads((out / "predictions.json").read_text())
    assert manifest["frames"] == 5 and manifest["scale"] == "relative" and manifest["skipped"] == []
    assert len(manifest["files"]) == 15 and all((out / f).exists() for f in manifest["files"])


def test_a_video_gives_as_many_depth_frames_as_it_has_and_a_side_by_side_mp4(test_frames, random_teacher, tmp_path):
    import av

    out = tmp_path / "out"
    assert _predict("--model", random_teacher, "--out", out, "--video-out", test_frames / "drive.mp4") == 0
    with av.open(str(test_frames / "drive.mp4")) as container:
        count = sum(1 for _ in container.decode(video=0))
    assert count == 5 and len(list((out / "drive").glob("frame_*_depth.png"))) == count
    with av.open(str(out / "drive_depth.mp4")) as container:
        frames = list(container.decode(video=0))
    assert len(frames) == count
    assert (frames[0].height, frames[0].width) == (64, 2 * 96)  # image and depth side by side


def test_bad_inputs_are_one_line_exit_2_and_leave_no_partial_file(test_frames, random_teacher, tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    good = (test_frames / "images" / "night_0.png").read_bytes()
    (bad / "a_good.png").write_bytes(good)
    (bad / "b_truncated.png").write_bytes(good[: len(good) // 2])
    (bad / "c_broken.mp4").write_bytes(b"not a video at all")
    out = tmp_path / "out"
    assert _predict("--model", random_teacher, "--out", out, bad) == 2
    (line,) = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert "b_truncated.png: not a readable image" in line
    # What was written is whole: the good image's files, no temporary or half file, no manifest.
    assert sorted(p.name for p in out.rglob("*")) == ["a_good_depth.png", "a_good_disp.jpeg"]

    assert _predict("--model", random_teacher, "--out", out, "--on-error", "skip", bad) == 0
    printed = capsys.readouterr().out
    assert "skipped 2 unreadable input(s)" in printed and "c_broken.mp4: not a video PyAV can decode" in printed
    manifest = json.loads((out / "predictions.json").read_text())
    assert manifest["frames"] == 1 and [s["input"].rsplit("/", 1)[-1] for s in manifest["skipped"]] == \
        ["b_truncated.png", "c_broken.mp4"]

    empty = tmp_path / "empty"
    empty.mkdir()
    not_a_model = tmp_path / "model.pt"
    torch.save({"weights": torch.zeros(2)}, not_a_model)
    for args, says in [((empty,), "no image or video files in it"),
                       ((bad, "--model", not_a_model), "is not a dasp-checkpoint-v1 checkpoint"),
                       ((test_frames / "images", "--out", "/proc/no-such/out"), "/proc/no-such/out")]:
        argv = [*args] if "--model" in args else [*args, "--model", random_teacher]
        if "--out" not in argv:
            argv += ["--out", tmp_path / "out2"]
        assert _predict(*argv) == 2
        (line,) = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
        assert says in line, line
    assert not (tmp_path / "out2").exists()


@pytest.mark.parametrize("fmt", ["onnx", "torchscript", "pt2"])
def test_export_writes_each_format_with_its_parity(random_teacher, tmp_path, fmt):
    out = tmp_path / f"depth.{fmt}"
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "export", "--model", random_teacher, "--format", fmt,
                           "--out", str(out), "--dynamic"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    error = float(proc.stdout.strip().rsplit(" ", 1)[-1])
    assert out.exists() and not Path(f"{out}.partial").exists()
    predictor = DepthPredictor.load(random_teacher, device="cpu")
    x = torch.rand(3, 3, 64, 96, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        eager = predictor.depth_net(x)[0]
        if fmt == "onnx":
            import onnxruntime as ort

            got = torch.from_numpy(ort.InferenceSession(str(out)).run(["disp"], {"image": x.numpy()})[0])
        elif fmt == "torchscript":
            got = torch.jit.load(str(out))(x)
        else:
            got = torch.export.load(str(out)).module()(x)
    assert error <= 1e-4 * float(eager.abs().max())
    torch.testing.assert_close(got, eager, rtol=1e-4, atol=1e-6)


def test_ray_data_gives_the_same_depth(test_frames, random_teacher, tmp_path, ray_local):
    import ray

    local, on_ray = tmp_path / "local", tmp_path / "ray"
    assert _predict("--model", random_teacher, "--out", local, "--format", "npy", test_frames / "images") == 0
    address = ray.get_runtime_context().gcs_address
    assert _predict("--model", random_teacher, "--out", on_ray, "--format", "npy", "--ray", "--address", address,
                    "--actors", "2", "--batch-size", "2", test_frames / "images") == 0
    names = sorted(p.relative_to(local) for p in local.rglob("*_depth.npy"))
    assert len(names) == 5 and names == sorted(p.relative_to(on_ray) for p in on_ray.rglob("*_depth.npy"))
    for name in names:
        np.testing.assert_allclose(np.load(on_ray / name), np.load(local / name), rtol=1e-5, atol=1e-5)
    manifest = json.loads((on_ray / "predictions.json").read_text())
    assert manifest["frames"] == 5 and len(manifest["files"]) == 10


def test_s3_in_and_out(test_frames, random_teacher, tmp_path, s3_server):
    from pipeline import storage

    client = s3_server.client()
    client.create_bucket(Bucket="predict")
    images = sorted((test_frames / "images").rglob("*.png"))
    for image in images:
        client.put_object(Bucket="predict", Key=f"in/{image.relative_to(test_frames / 'images')}",
                          Body=image.read_bytes())
    local = tmp_path / "local"
    assert _predict("--model", random_teacher, "--out", local, "--format", "npy", test_frames / "images") == 0
    assert _predict("--model", random_teacher, "--out", "s3://predict/out", "--format", "npy", "s3://predict/in") == 0
    for image in images:
        rel = image.relative_to(test_frames / "images").with_suffix("")
        remote = np.load(__import__("io").BytesIO(storage.read_bytes(f"s3://predict/out/{rel}_depth.npy")))
        np.testing.assert_allclose(remote, np.load(local / f"{rel}_depth.npy"), rtol=1e-6, atol=1e-6)
    assert json.loads(storage.read_bytes("s3://predict/out/predictions.json"))["frames"] == 5
