# The paper's reference numbers (Mottaghi et al., ECCV 2016), SUN RGB-D based ForScene, test set of 34,777
# sequences. Exact-sequence accuracy in percent, counted as the released code counts it: a sample is right
# when all 6 padded steps match; samples whose truth is all stop are left out (our metric `exact_moving`).
# Source: ../shared/REFERENCE.md, "Paper reference numbers".
paper: "What happens if... Learning to Predict the Effect of Forces in Images (ECCV 2016)"
metric: exact_moving
table1:
  resnet_depth: 19.8
  resnet: 16.9
  alexnet_depth: 17.5
  alexnet: 16.5
  regression_alexnet: 10.4
  nearest_neighbour_alexnet: 8.5
  chance: 0.1
table1_relaxed:
  alexnet_edit_1: 59.8   # edit distance <= 1
table2_held_out_alexnet:   # one category held out of training, full test set
  chair: 17.7
  table: 17.0
  desk: 15.4
  pillow: 15.5
  sofa_chair: 15.9
  sofa: 17.2
  bed: 15.9
  box: 14.6
  garbage_bin: 16.1
  shelf: 15.9
  average: 16.12
  all_categories_seen: 16.53
