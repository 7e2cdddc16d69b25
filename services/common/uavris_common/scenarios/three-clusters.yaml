# Fig. 9's 3-cluster case: K = 6 users in 3 NOMA clusters (M = 4 >= 3 beams).
name: three-clusters
description: "K=6 users, 3 NOMA clusters, M=4, N=24"
users: {num_users: 6}
