# paper-default with OMA (ZF across all K users), the RIS-OMA case of Figs. 8-9.
name: paper-oma
description: "paper-default with OMA (ZF SDMA over K=4 beams)"
users: {num_users: 4}
uav: {num_antennas: 4}
access: {multiple_access: oma}
