# A small v2 benchmark on the families the sim synthesiser grasps today (power only); README "Benchmark v2".
base: small
description: v2 power grasps on 7 families x 3 instances, for the baseline table
families: [bottle, can, mug, cup, wine_glass, sphere, banana]
grasp_kinds: [power]
instances_per_family: 3
sequences_per_object: 3
max_attempts: 12
splits:
  held_out_families: [bottle]
  test_instances_per_family: 1
  val_instances_per_family: 0
  user_test_fraction: 0.25
