description: >
  CPU minutes on the default dataset: reduced input size, narrow fc6/fc7 and RNN, trained from scratch.
defaults:
  input_size: 64
  batch_size: 64
  eval_batch_size: 256
  max_steps: 600
  optimizer: sgd
  lr: 1.0e-2
  lr_final: 1.0e-4
  momentum: 0.9
  weight_decay: 5.0e-4
  class_weight_power: 1.0
  pretrained: none
  val_every_n_epochs: 5
  checkpoint_every_n_steps: 50
  model_kwargs:
    fc_width: 512
    hidden: 256
