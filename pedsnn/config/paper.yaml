# The paper's values (docs/model.md#training). Every key can be overridden: pedsnn train --lr 0.001
jaad: null
carla_normal: null
carla_adverse: null
cache_dir: null
T: 9
stride: 4
task: recognition  # recognition (the paper's) | intent
intent_horizon: 30
input_crop: whole  # whole | pedestrian
crop_context: 1.5
protocol: grouped
jaad_split: protocol
jaad_split_ids: null
split:
- 0.7
- 0.15
- 0.15
oversample_jaad: true
augment: true
augment_mode: clip  # clip (one draw per clip) | frame (independent per frame)
flip_p: 0.5
brightness:
- 0.8
- 1.2
crop: 56
model: convsnn
input: dvs
tau: 2.0
v_th: 0.5
v_leak: 0.0
surrogate_scale: 0.3
backend: auto
pool: max
conv_bias: true
pad_mode: zero  # zero (the paper's) | neutral (conv1 reads frame - 127/255)
epochs: 15
batch_size: 32
lr: 0.005
betas:
- 0.9
- 0.999
eps: 1.0e-08
weight_decay: 0.0001
grad_clip: 1.0
class_weights: true
loss_norm: weights
plateau_factor: 0.5
plateau_patience: 2
early_stop_patience: 5
early_stop_delta: 0.001
seed: 42
workers: 2
threads: 0
device: cpu
bootstrap: 1000
max_train_clips: null
