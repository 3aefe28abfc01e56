# MuJoCo settings of gshoi's physical grasp checks (sim/: `gshoi sim eval`).
# SI units: metres, kilograms, seconds, radians. These values equal the defaults in
# sim/config.py (a test checks it); edit a copy and pass it with --config.

physics:
  # 2 ms: stable with the stiff contacts below (solref time constant >= 2 timesteps) and
  # fast enough (~500 steps per simulated second per direction).
  timestep: 0.002
  # Implicit in velocity: the actuators' damping (kv) and the joint armature stay stable at
  # this step even for the light fingertip bodies.
  integrator: implicitfast
  # Elliptic friction cones with a high impratio model sticking friction much better than
  # pyramidal ones: measured here, impratio >= 10 halves slip of a held object.
  cone: elliptic
  impratio: 10
  # Newton converges in a few iterations on these small problems; the generous limits only
  # matter for badly penetrating inputs.
  solver: newton
  iterations: 100
  ls_iterations: 50
  tolerance: 1.0e-8
  noslip_iterations: 0
  # Contact softness: a 5 ms time constant (MuJoCo's default is 20 ms) cut the steady
  # penetration of a held box from 3.2 mm to 0.24 mm in measurements here; damping ratio 1.
  solref: [0.005, 1.0]
  # Impedance 0.95 -> 0.99 over 1 mm of penetration: contacts stiffen as they deepen.
  solimp: [0.95, 0.99, 0.001, 0.5, 2.0]
  # Skin on household materials: sliding mu 0.5-1.0 in the tribology literature; 0.8 is
  # mid-range. Small torsional (m) and rolling friction stop held objects spinning in place.
  friction: [0.8, 0.005, 0.0001]
  # condim 4 = normal + 2 tangential + torsional friction (a pinch can resist twisting).
  condim: 4

object:
  # kg/m^3. Household objects are often hollow or filled: 500 (between wood and water)
  # gives a 208 g soda-can-sized cylinder and a 324 g tea box.
  density: 500.0
  # A mesh whose volume is within 0.5 % of its convex hull's is treated as convex: its hull
  # is used directly and CoACD is skipped (box, cylinder, sphere).
  convex_tolerance: 0.005
  # MuJoCo keeps at most this many vertices per hull (collision cost grows with it).
  max_hull_vertices: 128
  # null: cache decompositions next to the mesh (built-in shapes: ~/.cache/gshoi/hulls,
  # or $GSHOI_CACHE/hulls).
  cache_dir: null
  coacd:
    # Concavity threshold (fraction of the object's size): 0.05 keeps a mug's handle
    # hole and a torus's hole open with ~10-20 pieces in a few seconds.
    threshold: 0.05
    resolution: 1000
    preprocess_resolution: 40
    mcts_nodes: 20
    mcts_iterations: 100
    mcts_max_depth: 3
    max_convex_hull: 24
    max_ch_vertex: 128
    seed: 0

hand:
  # Capsule radius = this percentile of the skin's distance to the segment axis (robust to
  # knuckle bumps and nails).
  radius_percentile: 60.0
  # The palm is concave: its skin is split into (along, across) cells, one convex hull each,
  # so the hollow of the palm is not filled in.
  palm_pieces: [6, 4]
  # Soft tissue ~ water.
  density: 1000.0
  # Rotor-like inertia (kg m^2) added to each hinge: keeps fingertip joints (a few grams)
  # stable at a 2 ms step with the gains below.
  armature: 2.0e-4
  # Actuator damping as a fraction of critical (kv from kp and the joint inertia).
  dampratio: 1.0
  # The grip a holding hand applies (sim/squeeze.py): actuator targets past the pose.
  # "flexion": every flexion target squeeze_rad further closed (torque ~ kp x squeeze when a
  # finger is blocked). "contact": each finger within squeeze_reach_mm of the object gets the
  # torque J^T (f n) that presses its contact points along their normals with
  # squeeze_force_n newtons (targets offset by torque / kp, capped at squeeze_max_rad), so a
  # fingertip pad is pushed into the surface instead of curled across it.
  squeeze: contact
  squeeze_rad: 0.15
  squeeze_force_n: 3.0
  squeeze_reach_mm: 3.0
  squeeze_max_rad: 0.4
  # Fingers do not sag under their own weight (a living hand holds its pose).
  gravcomp: true
  # Joint limits = the hand model's anatomical limits widened by this much, and never
  # narrower than the pose itself.
  limit_margin_rad: 0.1
  # Position-actuator stiffness (N m/rad) as [twist, abduction, flexion] per joint kind.
  # With the squeeze above a blocked MCP presses with ~0.3 N m, i.e. a few newtons at the
  # fingertip, in the range of everyday grasp forces (not maximal strength).
  kp:
    mcp: [0.5, 1.0, 2.0]
    pip: [0.3, 0.3, 1.0]
    dip: [0.2, 0.2, 0.5]
    thumb_cmc: [1.0, 2.0, 3.0]
    thumb_mcp: [0.5, 0.5, 1.5]
    thumb_ip: [0.2, 0.2, 0.6]
  # Actuator torque limits (N m), well below maximal finger strength (MCP ~ 5 N m).
  torque_limit:
    mcp: [0.3, 0.5, 1.5]
    pip: [0.2, 0.2, 0.8]
    dip: [0.1, 0.1, 0.4]
    thumb_cmc: [0.5, 1.5, 2.0]
    thumb_mcp: [0.3, 0.3, 1.0]
    thumb_ip: [0.1, 0.1, 0.5]

stability:
  # settle: the grip first settles with gravity off (settle_s), then each gravity direction
  # starts from the settled state and is measured from the settled pose (the squeeze alone
  # moves a grasped object by millimetres to centimetres; that is not a failure to hold it).
  # release: each direction from the release pose, displacement measured from there (the
  # criterion before benchmark v2). docs/sim.md compares both with DexGraspNet's.
  criterion: settle
  # Seconds of the gravity-free settle. Measured on constructed can, box and mug grasps, the
  # settle displacement at 0.5 s is within 0.8 mm of its value at 1 s (docs/sim.md).
  settle_s: 0.5
  # The settle fails every direction when it moves the object more than this (the grasp
  # under test would no longer be the recorded one: the same tolerance as success_disp_mm)
  # or leaves the hand not touching it.
  max_settle_disp_mm: 20.0
  # settle criterion: a direction fails once hand-object contact has been absent this long.
  # A free object falls 12 mm in 50 ms, under success_disp_mm, so this only ends runs whose
  # object is already falling away.
  contact_grace_s: 0.05
  # Seconds simulated per gravity direction (ObMan and DexGraspNet use about 1 s).
  duration_s: 1.0
  gravity: 9.81
  # Six-direction test: a direction succeeds when the object moved less than this (settle:
  # at every step, from the settled pose; release: at the end, from the release pose) and the
  # hand still touches it (closer than contact_dist_mm) at the end.
  success_disp_mm: 20.0
  contact_dist_mm: 2.0

penetration:
  # Voxel pitch of the intersection volume. Volumes at different pitches are not comparable.
  voxel_pitch_mm: 2.0
