# Tools of the sewing cell (the paper's Fig. 1): two needle drivers with pentagonal prism adapters and a
# mandrel with an octagonal one. Format: visuoteach/vision/tools.py. Units: metres, radians.
#
# Needle driver tool frame: origin between the jaw tips, z along the shaft towards the tips, x across the
# jaws (the direction they open in). Mandrel tool frame: origin on the mandrel axis at mid-length, z along
# the axis.
version: 1
objects:
  # The curved needle (format: visuoteach/vision/sewing.py): a half circle 8 mm across.
  needle: {radius_m: 0.004, arc_rad: 3.141592653589793, wire_radius_m: 0.00025, grasp_angle_rad: 0.3}
tools:
  # The drivers' prisms sit 35 mm behind the jaws (they were 60 mm): vision's rotation error of a prism
  # (0.3-0.5 deg with these 10 mm markers at 0.3 m) reaches the jaws, and the needle, times that lever; at
  # 60 mm it was the largest share of the needle's error in the stitch (experiment sewing, seed 0: 3 of 8
  # stitches succeeded at 60 mm, 8 of 8 at 35 mm).
  driver_a:
    dictionary: DICT_4X4_50
    prism: {faces: 5, marker_size_m: 0.010, quiet_zone_m: 0.001, ids: [0, 1, 2, 3, 4]}
    T_tool_body: {translation: [0.0, 0.0, -0.035], rotvec: [0.0, 0.0, 0.0]}
    frames:
      # The drivers are mounted on their arms' flanges turned about the shaft so that, at the stitch's
      # start, joint 7 has room for the half turn each drives the needle by (A's insert, B's pull).
      flange: {translation: [0.0, 0.0, -0.150], rotvec: [0.0, 0.0, -1.815]}
  driver_b:
    dictionary: DICT_4X4_50
    prism: {faces: 5, marker_size_m: 0.010, quiet_zone_m: 0.001, ids: [5, 6, 7, 8, 9]}
    T_tool_body: {translation: [0.0, 0.0, -0.035], rotvec: [0.0, 0.0, 0.0]}
    frames:
      flange: {translation: [0.0, 0.0, -0.150], rotvec: [0.0, 0.0, 2.88]}
  mandrel:
    dictionary: DICT_4X4_50
    prism: {faces: 8, marker_size_m: 0.010, quiet_zone_m: 0.001, ids: [10, 11, 12, 13, 14, 15, 16, 17]}
    T_tool_body: {translation: [0.0, 0.0, -0.045], rotvec: [0.0, 0.0, 0.0]}
    frames:
      # Turned on arm C's flange so that its joint 7 sits near the middle of its range at home: the turn
      # presenting any slot pair (+-180 deg) then fits joint 7's +-170 deg.
      flange: {translation: [0.0, 0.0, -0.120], rotvec: [0.0, 0.0, 2.5]}
    design:
      outer_radius_m: 0.012
      wall_m: 0.001
      length_m: 0.060
      pair_direction: axial
      slot_length_m: 0.006
      slot_width_m: 0.003
      pair_spacing_m: 0.006
      rings_z_m: [-0.015, 0.0, 0.015]
      pairs_per_ring: 8
