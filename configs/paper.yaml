description: >
  The paper's recipe (Mottaghi et al. 2016, section 5 "Network and optimization parameters"), for a GPU:
  batch 128 (AlexNet image tower) / 96 (ResNet-18), 15,000 / 35,000 iterations, SGD with the learning rate
  going from 1e-2 to 1e-4 (geometric decay per step: the paper says "gradually decreases"), both towers
  initialised from ImageNet (torchvision's IMAGENET1K_V1 weights; pass --pretrained PATH offline), the M and
  depth filters N(0, 0.01), full-size network (fc6/fc7 4096, 1000 RNN hidden units), inverse-frequency q_t.
  Input 227 px for AlexNet as the authors' released code; 224 px for ResNet-18 (its native size). Momentum
  0.9 and weight decay 5e-4 are Caffe's AlexNet values (the paper does not give them). For speed on a recent
  GPU add --set precision=bf16-mixed --set channels_last=true (not the paper's setting).
  Protocol as the paper and the released code (data_trainval, 15k iterations): train on train + val for a fixed
  number of iterations, no model selection, test the last weights once.
  Depth (the _depth models): predicted from the single image, as the paper's "+ Depth" rows (Eigen et al.'s
  estimator there; here the newest finished `forscene-bench depth train` run on the same dataset, or
  --set depth_model=RUN_ID); --set depth=sensor reads the dataset's own depth instead.
defaults:
  depth: predicted
  train_splits: [train, val]
  model_selection: false
  pretrained: imagenet
  optimizer: sgd
  lr: 1.0e-2
  lr_final: 1.0e-4
  momentum: 0.9
  weight_decay: 5.0e-4
  class_weight_power: 1.0
  eval_batch_size: 256
  num_workers: 4
  val_every_n_epochs: 5
  checkpoint_every_n_steps: 500
  precision: 32-true
  model_kwargs: {}
models:
  "alexnet*":
    input_size: 227
    batch_size: 128
    max_steps: 15000
  "resnet*":
    input_size: 224
    batch_size: 96
    max_steps: 35000
  "regression_alexnet":  # the Table 1 regression baseline keeps its image tower's recipe
    input_size: 227
    batch_size: 128
    max_steps: 15000
  "regression_resnet":
    input_size: 224
    batch_size: 96
    max_steps: 35000
  "feedback_resnet_depth":  # ResNet-18 towers: as resnet
    input_size: 224
    batch_size: 96
    max_steps: 35000
  "cropforce*":  # beyond the paper: small towers from scratch (no ImageNet weights), the quick recipe, longer
    pretrained: none
    optimizer: adamw
    lr: 3.0e-4
    lr_final: 1.0e-4
    weight_decay: 1.0e-4
    class_weight_power: 0.0
    input_size: 64
    force_sigma_min_px: 6.0
    batch_size: 128
    max_steps: 10000
    model_kwargs:
      hidden: 256
      global_image: false
