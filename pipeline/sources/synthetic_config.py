"""The synthetic world's settings: sizes, sequences per split and domain, camera, traffic,
lighting and sensor (``dasp config defaults data`` prints them all)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from dasp.config import StrictModel, multiple_of_32

DATASET_NAME = "synthetic"

Split = Literal["train", "val", "test"]
Domain = Literal["day", "night"]


class SyntheticConfig(StrictModel):
    """Every knob of the synthetic world; the defaults make the demo dataset."""

    height: int = Field(192, ge=32, le=4096, description="Stored image height in pixels; a multiple of 32, "
                        "as training reads the stored size.")
    width: int = Field(640, ge=32, le=8192, description="Stored image width in pixels; a multiple of 32.")
    fov_deg: float = Field(82.0, gt=10.0, lt=170.0, description="Horizontal field of view (KITTI-like).")
    fps: float = Field(16.0, gt=0.0, description="Frame rate; RobotCar's front camera runs at ~16 Hz.")
    speed: float = Field(9.0, ge=0.0, le=40.0, description="Mean ego speed, m/s.")
    speed_jitter: float = Field(1.0, ge=0.0, description="Each sequence's speed is drawn in speed +- this.")
    camera_height: float = Field(1.65, gt=0.3, le=5.0, description="Camera height above the road, m.")
    yaw_amplitude_deg: float = Field(1.5, ge=0.0, le=20.0, description="Slow yaw wander on top of lane weaving.")
    pitch_amplitude_deg: float = Field(0.5, ge=0.0, le=10.0, description="Pitch wobble from road bumps.")
    lateral_amplitude: float = Field(0.25, ge=0.0, le=1.5, description="Lane weaving amplitude, m.")
    num_train_day_sequences: int = Field(6, ge=0, description="Day sequences in train/day.")
    num_train_night_sequences: int = Field(6, ge=0, description="Night sequences in train/night.")
    num_val_sequences: int = Field(1, ge=0, description="Night sequences in val/night (with depth).")
    num_test_sequences: int = Field(2, ge=0, description="Night sequences in test/night (with depth).")
    num_val_day_sequences: int = Field(1, ge=0, description="Day sequences in val/day (with depth): the teacher's own domain.")
    num_test_day_sequences: int = Field(1, ge=0, description="Day sequences in test/day (with depth).")
    frames_per_sequence: int = Field(120, ge=1, description="Rendered frames per sequence.")
    frame_ids: list[int] = Field([-1, 0, 1], description="Window offsets; must contain 0, e.g. [-2..2].")
    window_stride: int = Field(1, ge=1, description="Frames between consecutive window centres.")
    num_moving_cars: int = Field(4, ge=0, le=32, description="Moving cars; alternately oncoming and ahead.")
    parked_car_probability: float = Field(0.35, ge=0.0, le=1.0, description="Chance of a parked car per slot.")
    night_darkness: float = Field(0.99, ge=0.0, le=1.0, description="Share of daylight ambient gone at night.")
    gain: float = Field(2.0, gt=0.0, description="Night sensor gain; amplifies signal and noise alike.")
    noise_std: float = Field(0.006, ge=0.0, description="Night read-noise std before gain (linear, 0..1).")
    shot_noise: float = Field(0.01, ge=0.0, description="Night shot-noise variance per unit of signal.")
    day_noise_std: float = Field(0.002, ge=0.0, description="Day read-noise std (linear, 0..1).")
    night_exposure: float = Field(0.5, ge=0.0, le=1.0, description="Night shutter as a share of the frame interval (motion blur); 0 disables.")
    glare: float = Field(1.0, ge=0.0, description="Strength of night bloom and halos around lights; 0 disables.")
    max_depth: float = Field(80.0, gt=0.0, description="Depth beyond this is reported as 0 (no measurement).")
    render_distance: float = Field(150.0, gt=0.0, description="Boxes beyond this are not drawn (fog hides them).")
    seed: int = Field(0, description="Root seed; every sequence derives its own from it.")
    image_format: Literal["png", "jpeg"] = Field("png", description="Encoding of the stored frames.")
    jpeg_quality: int = Field(95, ge=1, le=100, description="JPEG quality when image_format is jpeg.")
    png_compression: int = Field(1, ge=0, le=9, description="PNG zlib level; 1 is fast and near minimal.")
    train_depth: bool = Field(False, description="Also store depth.npy in train splits (val/test always do).")
    max_samples_per_shard: int = Field(256, ge=1, description="Shard size target, in samples.")
    num_workers: int = Field(2, ge=0, description="Render processes for generate_dataset; 0 renders in-process.")

    @field_validator("height", "width")
    @classmethod
    def _trainable_size(cls, v: int) -> int:
        return multiple_of_32(v)

    @field_validator("frame_ids")
    @classmethod
    def _check_frame_ids(cls, v: list[int]) -> list[int]:
        if 0 not in v or sorted(set(v)) != v:
            raise ValueError("frame_ids must be sorted, unique and contain 0, e.g. [-1, 0, 1]")
        return v

    @model_validator(mode="after")
    def _check_window_fits(self) -> SyntheticConfig:
        span = self.frame_ids[-1] - self.frame_ids[0] + 1
        if self.frames_per_sequence < span:
            raise ValueError(
                f"frames_per_sequence={self.frames_per_sequence} is shorter than one window of frame_ids {self.frame_ids}"
            )
        return self
