# Issue 22 candidate: EGA-Net-S, depth only, on the Jacquard-scale simulated set
# (scripts/eganet-scale.sh WORK train-eganet-s-d [IMAGES]); the same data, preprocessing and budget
# for every candidate: heights above the local support, 112² crops, 8 epochs of the full set.
dataset: folder
dataset_options: {depth: stereo}
split: ow
folds: 10
fold: 0
val_fraction: 0.05
input_size: 112
augment: true
model: eganet
model_options: {base_channels: 16}
preprocessing: {view: topdown, depth_norm: height, channels: d, width_scale: 64.0,
                resolution: 0.0025, ground: local}
epochs: 8
batch_size: 16
lr: 0.001
scheduler: cosine
seed: 0
loss_quality: 5.0
loss_positive_weight: 10.0
