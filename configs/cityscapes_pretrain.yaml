# Cityscapes pre-training (the "Ours-CS" model of the paper): 30-frame snippets of
# leftImg8bit_sequence (train), 5 consecutive frames per sample, 200 epochs; depth from the
# disparity maps. Continue on KITTI with kitti_finetune.yaml (Ours-CS+ft-K).
#   torchrun --nproc_per_node 2 -m flowgru train --config cityscapes_pretrain --out runs/cityscapes_pretrain
model:
  variant: official
  width: 1.0
data:
  kind: cityscapes
  root: data/cityscapes    # leftImg8bit_sequence/ and disparity/ + camera/
  split: train             # Cityscapes split folder(s), comma-separated
  crop: [320, 960]         # [height, width]
  clip_length: 5           # frames per sample
  chunk_size: 30           # one sample per 30-frame snippet
  frame_offset: 0
  flow: dis
  workers: 4
optim:
  lr: 1.0e-4
  betas: [0.9, 0.999]
  milestones: [100, 140, 170]
  gamma: 0.5
train:
  epochs: 200
  batch_size: 16
  bptt: 1
  log_every: 20
  image_every: 500
  ckpt_every: 1000
val:
  root: null
