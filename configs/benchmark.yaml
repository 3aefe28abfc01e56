# Presets of the synthetic hand-object benchmark (`gshoi dataset make --preset NAME`).
# These equal the defaults embedded in gshoi/data/build.py (PRESETS; a test checks it).
# To customise, write a file with `base: small|full` and only the fields to change, e.g.
#   base: full
#   fit: {iters: 300}
# and pass it with `--preset my.yaml`. Units: metres, radians, millimetres where named *_mm.
presets:
  small:
    description: every family once, 3 grasps requested each (kinds rotating), light fits
    families: all                 # or a list of family names (gshoi.data.families.FAMILIES)
    synth: sim                    # --synth: sim (closed in MuJoCo, the sim extra) or v1 (the old synthesiser)
    instances_per_family: 1       # --objects
    sequences_per_object: 3       # --sequences-per-object: a request; an object yields fewer when
                                  # max_attempts run out
    frames: 40                    # synth v1 only: per sequence, at fps (sim: its phases, ~90 at 30 fps)
    fps: 30.0                     # synth v1 only
    grasp_kinds: null             # null: sim all five (power, precision, pinch, lateral, hook), object k
                                  # of the plan starting at kind k mod 5; v1 its default schedule
    max_attempts: null            # candidates per object; null: the synthesiser's default (sim: 6 x requested)
    fit:                          # object Gaussians: fit_object_gaussians(...) settings
      num_gaussians: 1500
      iters: 100
      image_size: 64
      views: 24
    splits:                       # by object; test objects are never seen in training
      held_out_families: [bottle, can]     # every instance goes to test
      test_instances_per_family: 0        # of families with >= 3 instances
      val_instances_per_family: 0
      user_test_fraction: 0.25            # of user meshes (--meshes), at least 1 when >= 2
    noise:                        # the paper's protocol on a 24-component pose PCA
      trans_std: 0.01
      rot_std: 0.05
      pose_unit: raw              # raw (GeneOH literal) or whitened PCA coefficients
      pose_std: null              # null: calibrate to target_mpjpe_mm; a number: use it as is
      target_mpjpe_mm: 23.0
      tolerance_mm: 2.0
      pca_components: 24
      calibration_frames: 1000
      tracker: true               # also write tracker.npz (TrackerNoise, scaled to the target below)
      tracker_target_mpjpe_mm: 17.5
      tracker_tolerance_mm: 2.5
      tracker_occlusion: true     # larger errors on fingers the object hides from TrackerNoise.camera
  full:
    description: 16 families x 8 instances x 12 grasps requested, fuller fits, a val split
    families: all
    synth: sim
    instances_per_family: 8
    sequences_per_object: 12
    frames: 40
    fps: 30.0
    grasp_kinds: null
    max_attempts: null
    fit:
      num_gaussians: 2000
      iters: 150
      image_size: 64
      views: 32
    splits:
      held_out_families: [bottle, can]
      test_instances_per_family: 1        # one more instance of every other family to test
      val_instances_per_family: 1         # and the one before it to val
      user_test_fraction: 0.25
    noise:
      trans_std: 0.01
      rot_std: 0.05
      pose_unit: raw
      pose_std: null
      target_mpjpe_mm: 23.0
      tolerance_mm: 2.0
      pca_components: 24
      calibration_frames: 1000
      tracker: true
      tracker_target_mpjpe_mm: 17.5
      tracker_tolerance_mm: 2.5
      tracker_occlusion: true
