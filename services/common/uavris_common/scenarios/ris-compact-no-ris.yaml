# ris-compact without the RIS: the no-RIS control. Everything else is ris-compact.
name: ris-compact-no-ris
description: "ris-compact without a RIS (control)"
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
  mode: none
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
