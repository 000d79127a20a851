description: >
  The built-in default: about 10 minutes a network on a 2-core CPU on the standard dataset (960 procedural
  rooms, 13,164 training pushes). It departs from the paper's recipe (configs/paper.yaml) where a few hundred
  CPU steps from scratch need it. The settings below were measured on the format-2 default dataset (200 rooms;
  val exact, most-frequent baseline 10-14%) unless a line says otherwise; the protocol (which weights are
  tested, the mirror average) and the warm-up were re-decided on the standard dataset's validation split
  (docs/protocol.md):
  * 64 px input (the smallest AlexNet's pooling stack accepts is 63), fc6/fc7 512 wide and 256 RNN hidden
    units instead of 4096 / 1000, no ImageNet init;
  * the force blob widened to sigma = 6 input px (force_sigma_min_px): the paper code's 5 px at 640 px source
    is 0.5 px at 64 px, a one-pixel dot whose colour the from-scratch force tower learns slowly. Measured with
    the force tower alone learning the azimuth class (dataset format 1, 300 AdamW steps, lr 1e-3): 61% val
    accuracy at sigma 2 px, 74% at 6 px;
  * AdamW instead of SGD (SGD from scratch does not start learning within this budget), lr 3e-4 -> 1e-4
    (the same force-tower probe: 85% at lr 3e-4, 66% at 3e-3, 74% at 1e-3);
  * 1,200 steps: with He init of the from-scratch AlexNet towers (baselines/towers.py), alexnet reached 35.5%
    test exact after 800 steps (val exact 22.0% at step 218, 33.5% at 654, still rising), level with the
    force_direction rule's 35.3%; 1,200 steps fit the 10-minute budget on 2 cores (the ResNets on batches of
    16, see models: below; speed/bench_budget.py times one run of each);
  * W0 and the I-block of W drawn from N(0, 0.02) instead of N(0, 0.001) (with 0.001 the towers get almost
    no gradient in the first hundreds of steps);
  * mirror augmentation (hflip): a random half of each training batch seen in a mirror (image, box, impact
    pixel, azimuth 180 - phi, labels x -> -x; the physics is symmetric), against overfitting the ~1,300
    training pushes (val exact 18.6% best without, 22.5% with, 400 steps);
  * unweighted cross entropy (class_weight_power 0): with the paper's inverse-frequency q_t the rare "keep
    moving" classes at late steps get most of the weight, and in this budget the model never predicts stop
    (0% val exact after 200 steps).
defaults:
  input_size: 64
  force_sigma_min_px: 6.0
  hflip: true
  batch_size: 32
  eval_batch_size: 256
  max_steps: 1200
  optimizer: adamw
  lr: 3.0e-4
  lr_final: 1.0e-4
  momentum: 0.9
  weight_decay: 1.0e-4
  class_weight_power: 0.0
  pretrained: none
  val_every_n_epochs: 2
  checkpoint_every_n_steps: 100
  # the protocol of every network row (benchmark/train/protocol.py, docs/protocol.md): test the last weights with
  # the mirror average; validate at steps 400, 800 and 1200 without acting on it, so the choice can be re-made on
  # validation from any finished run (experiments/protocol_on_val.py)
  model_selection: false
  eval_mirror: true
  val_every_n_steps: 400
  model_kwargs:
    fc_width: 512
    hidden: 256
    input_init_std: 0.02
models:
  "alexnet*": &paper_four  # the paper's four CNN-RNNs (alexnet, alexnet_depth, resnet, resnet_depth; not regression_*):
    # * force_warmup_steps 600: the from-scratch AlexNet force tower first learns to read synthetic force images
    #   (benchmark/train/force_warmup.py; no dataset push). Chosen on validation (docs/protocol.md, standard
    #   dataset, seed 0): val exact +7.4 for resnet_depth, -1.3 for alexnet_depth, +3.1 pooled; kept for the four.
    #   (The mirror average and last-weights testing are the defaults' protocol above, also chosen on validation.)
    # * fused_optimizer: torch's fused AdamW kernel, the same update in one pass over the weights (to float rounding,
    #   tests/test_training.py): per step on synthetic batches, 2 threads, alexnet_depth 328 -> 234 ms, resnet_depth
    #   658 -> 575 ms (speed/bench_training.py model_throughput); for the 10-minute budget on 2 CPU cores
    force_warmup_steps: 600
    fused_optimizer: true
  "resnet*":  # the paper_four settings above, and batches of 16 for the 10-minute budget on 2 CPU cores: a ResNet-18
    # step costs ~2.5x an AlexNet one here (at batch 32, 1,200 steps: resnet_depth 1,018 s alone on a slow day).
    # Batch 16 halves the step, 575 -> 309 ms, for the same 1,200 steps. Cutting steps instead lost the margin:
    # 700 steps at batch 32 gave resnet 35.3, resnet_depth 35.9 test exact (seed 0; 1,200 steps: 39.5, 38.3).
    # Measured in README "Floors and ceilings" (seeds 0-2, and one run of each alone on 2 threads, timed).
    <<: *paper_four
    batch_size: 16
  "cropforce*":  # beyond the paper (baselines/feedback_net.py): 0.5-1.0M parameters from scratch learn faster at
    # lr 1e-3 -> 1e-4 (seed 0 / 1 val exact 37.3 / 38.9, test 41.0 / 41.0) than at 3e-4 (37.7 / -, 40.0 / -) or
    # with 3,000 steps at 3e-4 (37.7 / 37.3, 41.1 / 39.0); model_kwargs fc_width and input_init_std are unused.
    # Without the whole-image tower (only the object-centred crop sees the image) validation exact rose from
    # 37.3 / 38.9 / 38.2 to 39.0 / 40.0 (seeds 0 / 1 / 2): the README's ablation
    lr: 1.0e-3
    model_kwargs:
      global_image: false
