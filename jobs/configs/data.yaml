# The synthetic dataset on a cluster (dasp submit data --config jobs/configs/data.yaml --out s3://...),
# at the paper's 320x576 RobotCar run size; every other key at its default. Generated with
# `dasp config defaults data`, then height and width set.
# Stored image height in pixels.
height: 320
# Stored image width in pixels.
width: 576
# Horizontal field of view (KITTI-like).
fov_deg: 82.0
# Frame rate; RobotCar's front camera runs at ~16 Hz.
fps: 16.0
# Mean ego speed, m/s.
speed: 9.0
# Each sequence's speed is drawn in speed +- this.
speed_jitter: 1.0
# Camera height above the road, m.
camera_height: 1.65
# Slow yaw wander on top of lane weaving.
yaw_amplitude_deg: 1.5
# Pitch wobble from road bumps.
pitch_amplitude_deg: 0.5
# Lane weaving amplitude, m.
lateral_amplitude: 0.25
# Day sequences in train/day.
num_train_day_sequences: 6
# Night sequences in train/night.
num_train_night_sequences: 6
# Night sequences in val/night (with depth).
num_val_sequences: 1
# Night sequences in test/night (with depth).
num_test_sequences: 2
# Day sequences in val/day (with depth): the teacher's own domain.
num_val_day_sequences: 1
# Day sequences in test/day (with depth).
num_test_day_sequences: 1
# Rendered frames per sequence.
frames_per_sequence: 120
# Window offsets; must contain 0, e.g. [-2..2].
frame_ids: [-1, 0, 1]
# Frames between consecutive window centres.
window_stride: 1
# Moving cars; alternately oncoming and ahead.
num_moving_cars: 4
# Chance of a parked car per slot.
parked_car_probability: 0.35
# Share of daylight ambient gone at night.
night_darkness: 0.99
# Night sensor gain; amplifies signal and noise alike.
gain: 2.0
# Night read-noise std before gain (linear, 0..1).
noise_std: 0.006
# Night shot-noise variance per unit of signal.
shot_noise: 0.01
# Day read-noise std (linear, 0..1).
day_noise_std: 0.002
# Night shutter as a share of the frame interval (motion blur); 0 disables.
night_exposure: 0.5
# Strength of night bloom and halos around lights; 0 disables.
glare: 1.0
# Depth beyond this is reported as 0 (no measurement).
max_depth: 80.0
# Boxes beyond this are not drawn (fog hides them).
render_distance: 150.0
# Root seed; every sequence derives its own from it.
seed: 0
# Encoding of the stored frames.
image_format: "png"
# JPEG quality when image_format is jpeg.
jpeg_quality: 95
# PNG zlib level; 1 is fast and near minimal.
png_compression: 1
# Also store depth.npy in train splits (val/test always do).
train_depth: false
# Shard size target, in samples.
max_samples_per_shard: 256
# Render processes for generate_dataset; 0 renders in-process.
num_workers: 2
