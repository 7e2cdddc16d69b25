# The paper's main setting (Liu, Liu, Chen, JSAC 2021, Table II and Sec. IV):
# K = 4 users in 2 NOMA clusters, M = 4 UAV antennas, N = 24 RIS elements,
# 3D radio map on. Values the paper leaves out are chosen in docs/model.md.
name: paper-default
description: "K=4, M=4, N=24, NOMA (2 clusters), radio map, D-DQN-ready"
uav:
  altitude_m: 100.0
  num_antennas: 4
  speed_mps: 5.0
users:
  num_users: 4
ris:
  mode: controlled
  num_elements_h: 6
  num_elements_v: 4
channel:
  mode: radiomap
  carrier_ghz: 2.0
  noise_psd_dbm_hz: -169.0
access:
  multiple_access: noma
  decoding_order: dynamic
  power_allocation: agent
episode:
  length_slots: 60
