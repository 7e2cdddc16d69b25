# A geometry where the RIS matters (issue #13, docs/model.md "A geometry where the RIS
# matters"): the users roam a 16 m hot-spot in a courtyard closed by three 15 m blocks;
# the RIS (8 x 8 = 64 elements) hangs 20 m up on the north facade of a 30 m tower on the
# courtyard's south side, above the roofs, so it sees the whole courtyard and the UAV
# anywhere over the area (no blocked-RIS-link penalty). The UAV flies at 30 m, inside
# the UMi-AV range (22.5, 300] m and low enough that the blocks hide the courtyard
# from it unless it is within ~20-40 m of it. Chosen from the link budget
# (`uavris reproduce ris-gain`): with the RIS aligned to a user it adds >= 3 dB to
# that user's channel in about half of the user-slots. The buildings are
# uavris_agent.ris_gain.courtyard_boxes(12, 20), the sweep's family at this point.
# The RIS is driven by the closed form (ris.mode: aligned); set ris.mode=controlled
# for the paper's 64 phase actions.
name: ris-compact
description: "K=4 NOMA users in a courtyard hot-spot, RIS N=64 at 20 m above the roofs, UAV at 30 m"
area: {x_min_m: 0.0, x_max_m: 300.0, y_min_m: 0.0, y_max_m: 300.0}
uav:
  altitude_m: 30.0
  num_antennas: 4
  speed_mps: 5.0
users:
  num_users: 4
  region: hotspot
  hotspot_center_m: [150.0, 12.0]
  hotspot_half_size_m: 8.0
ris:
  mode: aligned
  num_elements_h: 8
  num_elements_v: 8
  position_m: [150.0, 0.0, 20.0]
  facing: "+y"
buildings:
  source: list
  boxes:
    - {x_min_m: 135.0, x_max_m: 165.0, y_min_m: -20.0, y_max_m: 0.0, height_m: 30.0}  # RIS tower
    - {x_min_m: 122.0, x_max_m: 140.0, y_min_m: 0.0, y_max_m: 48.0, height_m: 15.0}   # west block
    - {x_min_m: 160.0, x_max_m: 178.0, y_min_m: 0.0, y_max_m: 48.0, height_m: 15.0}   # east block
    - {x_min_m: 122.0, x_max_m: 178.0, y_min_m: 30.0, y_max_m: 48.0, height_m: 15.0}  # north block
channel:
  mode: radiomap
  carrier_ghz: 2.0
  noise_psd_dbm_hz: -169.0
access:
  multiple_access: noma
  decoding_order: dynamic
  power_allocation: agent
  # without a RIS about half of the user-slots meet R_min under a hovering UAV
  max_tx_power_dbm: 10.0
episode:
  length_slots: 60
