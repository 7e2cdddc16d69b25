# A small scenario for tests and quick experiments: K = 2 users (one NOMA
# cluster), M = 2, N = 4. Its joint action set (5 * 3^4 * 3^2 = 3645) is small
# enough for a joint Q-head, so the paper's literal joint action can be tried.
name: small
description: "K=2, M=2, N=4, NOMA (1 cluster), 3GPP channel, 20-slot episodes"
area: {x_max_m: 200.0, y_max_m: 200.0}
uav: {altitude_m: 60.0, num_antennas: 2}
users: {num_users: 2}
ris: {num_elements_h: 2, num_elements_v: 2, position_m: [100.0, 0.0, 15.0]}
buildings: {source: none}
channel: {mode: 3gpp}
episode: {length_slots: 20}
