# LEAP Hand (right), Shaw, Agarwal & Pathak, "LEAP Hand: Low-Cost, Efficient, and
# Anthropomorphic Hand for Robot Learning", RSS 2023.
#
# APPROXIMATE kinematic model, written by hand because the mujoco-menagerie package downloads
# its models at run time (fails offline). Source of the numbers: the joint origins and axes of
# the LEAP hand's published right-hand URDF (LEAP_Hand_Sim robot.urdf, also dexsuite dex-urdf
# leap_hand_right.urdf), composed at q = 0 and re-expressed in the palm frame below, rounded to
# 0.1 mm; lateral offsets under 1 mm were dropped, so each finger is a straight line in the palm
# plane. Fingertip points are the URDF's "*_tip_head" points (centre of the white tip pad).
# Joint limits: the URDF / LEAP API "sim" limits (rad, 0 = flat hand = servo position pi).
# Orders of magnitude to check it against: proximal (MCP axis -> PIP) 53 mm, middle 36 mm,
# distal to tip pad 48 mm, 45.4 mm between finger centrelines (index-to-ring 91 mm); the LEAP
# hand is about 1.3-1.6x a human hand (fingers 1.3x, palm breadth ~2x).
#
# Palm frame (gshoi's hand convention, right hand): origin = a virtual wrist at the base of
# the palm (where the hand mounts, 100 mm behind the MCP axes in the URDF) on the middle
# finger's centreline in the plane of the finger axes; +x towards the fingertips, +y the palm
# normal (the side the fingers flex to), +z towards the thumb. Units: mm (converted to m on load).
#
# Each chain lists its joints proximal to distal. `offset` is the joint's position relative to
# the previous joint (the first one: relative to the palm origin) at q = 0; `axis` is the joint
# axis in the palm frame at q = 0 (positive angle = right-hand rule about it); `tip` is the
# fingertip relative to the last joint. Kinematic order differs from servo order: on the LEAP
# hand the MCP flexion servo (ID 1) sits on the palm and carries the abduction servo (ID 0).
#
# Optional retargeting keys per chain (hardware/retarget.py; chain names = human fingers):
#   retarget_base: [robot point, human keypoint]: origin of the fingertip vector; the robot
#     point is `palm` (the origin) or the chain's first joint. Fingers use their MCPs, so the
#     LEAP's twice-human palm breadth does not turn into sideways finger targets.
#   retarget_vector: {robot: [point, point], human: [keypoint, keypoint]}: a second vector
#     matched too (points: this chain's joints or `tip`), here MCP -> PIP (thumb MCP -> IP),
#     which settles each finger's redundant 4th joint the human way.
#   retarget_scale: robot/human size ratio for this chain (default: ratio of the robot's and
#     the built-in human hand's base -> tip distances at rest, 1.27-1.41 for these fingers).
#     The thumb is mounted at the base of a palm about as long as a human's, so its tip
#     workspace matches a human thumb at about 1.0: sampled over its joint range it holds the
#     built-in hand's named-pose thumb tips within ~3 mm at 1.0 but misses them by 17-41 mm at
#     1.2-1.36 (tests/hardware/test_retarget.py checks this).
name: leap_hand
side: right
units: mm
chains:
  index:
    joints:
      - {name: index_mcp, offset: [93.0, 0.0, 45.4], axis: [0, 0, 1], limits: [-0.314, 2.23]}
      - {name: index_abd, offset: [38.1, 0.0, 0.0], axis: [0, 1, 0], limits: [-1.047, 1.047]}
      - {name: index_pip, offset: [15.0, 0.0, 0.0], axis: [0, 0, 1], limits: [-0.506, 1.885]}
      - {name: index_dip, offset: [36.1, 0.0, 0.0], axis: [0, 0, 1], limits: [-0.366, 2.042]}
    tip: [48.0, 0.0, 0.0]
    retarget_base: [index_mcp, index_mcp]
    retarget_vector: {robot: [index_mcp, index_pip], human: [index_mcp, index_pip]}
  middle:
    joints:
      - {name: middle_mcp, offset: [93.0, 0.0, 0.0], axis: [0, 0, 1], limits: [-0.314, 2.23]}
      - {name: middle_abd, offset: [38.1, 0.0, 0.0], axis: [0, 1, 0], limits: [-1.047, 1.047]}
      - {name: middle_pip, offset: [15.0, 0.0, 0.0], axis: [0, 0, 1], limits: [-0.506, 1.885]}
      - {name: middle_dip, offset: [36.1, 0.0, 0.0], axis: [0, 0, 1], limits: [-0.366, 2.042]}
    tip: [48.0, 0.0, 0.0]
    retarget_base: [middle_mcp, middle_mcp]
    retarget_vector: {robot: [middle_mcp, middle_pip], human: [middle_mcp, middle_pip]}
  ring:
    joints:
      - {name: ring_mcp, offset: [93.0, 0.0, -45.4], axis: [0, 0, 1], limits: [-0.314, 2.23]}
      - {name: ring_abd, offset: [38.1, 0.0, 0.0], axis: [0, 1, 0], limits: [-1.047, 1.047]}
      - {name: ring_pip, offset: [15.0, 0.0, 0.0], axis: [0, 0, 1], limits: [-0.506, 1.885]}
      - {name: ring_dip, offset: [36.1, 0.0, 0.0], axis: [0, 0, 1], limits: [-0.366, 2.042]}
    tip: [48.0, 0.0, 0.0]
    retarget_base: [ring_mcp, ring_mcp]
    retarget_vector: {robot: [ring_mcp, ring_pip], human: [ring_mcp, ring_pip]}
  # At q = 0 the LEAP thumb lies in the palm plane pointing sideways (+z) from the base of the
  # palm. cmc swings it towards the palm (opposition), axl turns it about its own axis, mcp and
  # ipl flex it towards the fingers.
  thumb:
    retarget_scale: 1.0
    retarget_base: [palm, wrist]
    joints:
      - {name: thumb_cmc, offset: [30.7, 2.1, 36.2], axis: [-1, 0, 0], limits: [-0.349, 2.094]}
      - {name: thumb_axl, offset: [-13.0, 0.0, 14.3], axis: [0, 0, 1], limits: [-0.47, 2.443]}
      - {name: thumb_mcp, offset: [0.0, -14.5, 17.0], axis: [0, 1, 0], limits: [-1.20, 1.90]}
      - {name: thumb_ipl, offset: [0.0, -0.2, 46.6], axis: [0, 1, 0], limits: [-1.34, 1.88]}
    tip: [0.0, 15.0, 60.0]
    retarget_vector: {robot: [thumb_mcp, thumb_ipl], human: [thumb_mcp, thumb_ip]}
