# FlowGRU as the paper / the authors' release trains it on KITTI (Eigen split).
# Two GPUs, ~10 days in the paper:
#   torchrun --nproc_per_node 2 -m flowgru train --config kitti_paper --out runs/kitti_paper
# Paths are relative to the working directory; copy the authors' eigen_train_video.txt /
# eigen_val_video.txt split files to data/splits/ (or point --set data.split=... at them).
model:
  variant: official        # the released network (5.7 M parameters at width 1)
  width: 1.0
  memory: flowgru
  confidence: true
  refine: true
  epsilon: 1.0
data:
  kind: kitti
  root: data/kitti_raw     # KITTI raw: DATE/DRIVE/image_0X/data/*.png (+ calib)
  split: data/splits/eigen_train_video.txt   # rows "DATE/DRIVE/image_0X CHUNK"
  gt: annotated            # proj_depth/groundtruth depth-annotation maps, not raw Velodyne
  gt_root: null            # or the separate KITTI depth-annotation tree (train/ val/)
  crop: [320, 960]         # [height, width]: one random crop per clip
  clip_length: 20          # consecutive frames per sample
  chunk_size: 50           # a sample starts at a random frame of its 50-frame chunk
  frame_offset: 5          # skip frames without annotated depth
  flow: dis                # OpenCV DIS (medium), computed once and cached
  flow_cache: null         # default: ROOT/flow_cache
  workers: 4
optim:
  lr: 1.0e-4               # epochs 1-99
  betas: [0.9, 0.999]
  eps: 1.0e-8
  weight_decay: 0.0
  milestones: [100, 140, 170]   # lr halves: 5e-5 (100-139), 2.5e-5 (140-169), 1.25e-5 (170-)
  gamma: 0.5
  grad_clip: null
loss:                      # the paper's weights (eqs. 7-13)
  depth_smoothness: 0.1    # lambda_D
  flow_smoothness: 0.1     # lambda_O
  flow: 0.05               # lambda
  alpha: 0.5
  beta: 0.85
  gamma: 10.0
train:
  epochs: 200
  batch_size: 16           # global: 8 per GPU on 2 GPUs
  bptt: 1                  # K = 1: one optimiser step per frame, state carried detached
  precision: fp32
  seed: 0
  device: auto
  log_every: 20
  image_every: 500
  ckpt_every: 1000
  keep_last: 3
  max_steps: null
  init_from: null
val:
  root: data/kitti_raw
  split: data/splits/eigen_val_video.txt
  every: 1
  frames: 30
  sequences: 4
  size: [320, 960]         # frames and flow area-resized to 960x320, prediction resized back
  flow: dis
  cap: 80.0
  crop: garg
