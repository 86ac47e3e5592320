# Ours-CS+ft-K: fine-tune the Cityscapes model (cityscapes_pretrain.yaml) on the KITTI Eigen
# training split for 100 epochs; otherwise the kitti_paper.yaml setting.
#   torchrun --nproc_per_node 2 -m flowgru train --config kitti_finetune --out runs/kitti_finetune
# The schedule for the fine-tuning stage is not stated by the paper or the release notes;
# the release's step schedule is compressed to 100 epochs here (halving at 50, 70, 85).
model:
  variant: official
  width: 1.0
data:
  kind: kitti
  root: data/kitti_raw
  split: data/splits/eigen_train_video.txt
  gt: annotated
  crop: [320, 960]
  clip_length: 20
  chunk_size: 50
  frame_offset: 5
  flow: dis
  workers: 4
optim:
  lr: 1.0e-4
  betas: [0.9, 0.999]
  milestones: [50, 70, 85]
  gamma: 0.5
train:
  epochs: 100
  batch_size: 16
  bptt: 1
  log_every: 20
  image_every: 500
  ckpt_every: 1000
  init_from: runs/cityscapes_pretrain/model.safetensors
val:
  root: data/kitti_raw
  split: data/splits/eigen_val_video.txt
  size: [320, 960]
  flow: dis
