# Candidate: the default recipe (ggcnn2-dr-dl, shipped as ggcnn2-dr) on the training data plus
# the everyday objects (scripts/model-card-dr.sh generate-everyday, then this config).
dataset: folder
dataset_options: {depth: stereo}
split: ow
folds: 10
fold: 0
val_fraction: 0.1
input_size: 112
augment: true
model: ggcnn2
model_options: {upsample: bilinear}  # the layout ggcnn2-dr was trained with, written out
preprocessing: {view: topdown, depth_norm: height, channels: d, width_scale: 64.0,
                resolution: 0.0025, ground: local}
epochs: 20
batch_size: 8
lr: 0.001
scheduler: cosine
seed: 0
loss_quality: 5.0
loss_positive_weight: 10.0
