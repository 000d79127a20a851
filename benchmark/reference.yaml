# The paper's reference numbers (Mottaghi et al., ECCV 2016), percent, on the paper's own dataset: ForScene
# built from SUN RGB-D, test set of 34,777 sequences, GPU, the paper's recipe. Source: Tables 1 and 2 (see
# docs/conventions.md, "Paper reference numbers"). `forscene-bench leaderboard` prints each number beside both
# of our readings (below) and marks it as another dataset; it is never averaged with ours. Package data of
# `benchmark` (pyproject.toml), read by benchmark/leaderboard.py with importlib.resources, so an installed wheel
# has it too.
paper: "What happens if... Learning to Predict the Effect of Forces in Images (ECCV 2016)"
dataset: "ForScene built from SUN RGB-D, 34,777 test sequences"
test_sequences: 34777
# Which of our metrics a paper number is: two readings, neither claimed.
readings:
  exact: >-
    the paper scores "34,777 test sequences", the whole test list, which suggests that sequences whose truth
    is all stop were counted: our `exact` (all test sequences).
  exact_moving: >-
    the authors' released training monitor leaves out samples whose truth is all stop (a sample is right when
    all 6 padded steps match): our `exact_moving`.
table1:   # exact-sequence accuracy, full test set
  resnet_depth: 19.8
  resnet: 16.9
  alexnet_depth: 17.5
  alexnet: 16.5
  regression_alexnet: 10.4
  nearest_neighbour_alexnet: 8.5
  chance: 0.1
table1_relaxed:
  alexnet_edit_1: 59.8   # edit distance <= 1 (our `edit_1`)
table2_held_out_alexnet:   # AlexNet with one category held out of training: exact accuracy on the full test set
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
